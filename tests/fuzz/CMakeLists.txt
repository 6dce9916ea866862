# libFuzzer targets (issue 10). Configure with clang and -DMAPKEEP_FUZZ=ON (scripts/fuzz does);
# every mapkeep library is then built with -fsanitize=fuzzer-no-link,address,undefined.
# A 30-second smoke of each target is a ctest with the label "fuzz" (excluded from the default
# test command; run with `ctest -L fuzz`).
set(MAPKEEP_FUZZ_SECONDS 30 CACHE STRING "seconds per fuzz target in the ctest smoke")
function(mapkeep_add_fuzzer name)
  cmake_parse_arguments(ARG "" "SEEDS" "SOURCES;DEPS" ${ARGN})
  mapkeep_add_executable(${name} SOURCES ${ARG_SOURCES} DEPS ${ARG_DEPS})
  if(NOT TARGET ${name})
    return()
  endif()
  target_link_options(${name} PRIVATE -fsanitize=fuzzer)
  add_test(NAME ${name}_smoke
    COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/run_fuzzer.sh $<TARGET_FILE:${name}> ${ARG_SEEDS}
            ${MAPKEEP_FUZZ_SECONDS} ${CMAKE_CURRENT_BINARY_DIR}/corpus/${name})
  set_tests_properties(${name}_smoke PROPERTIES LABELS fuzz TIMEOUT 600)
endfunction()

mapkeep_add_fuzzer(fuzz_pcd SOURCES fuzz_pcd.cpp DEPS mapkeep_io SEEDS pcd)
mapkeep_add_fuzzer(fuzz_ply SOURCES fuzz_ply.cpp DEPS mapkeep_io SEEDS ply)
mapkeep_add_fuzzer(fuzz_las SOURCES fuzz_las.cpp DEPS mapkeep_io SEEDS las)
mapkeep_add_fuzzer(fuzz_kitti SOURCES fuzz_kitti.cpp DEPS mapkeep_io SEEDS kitti)
mapkeep_add_fuzzer(fuzz_session SOURCES fuzz_session.cpp DEPS mapkeep_io SEEDS session)
mapkeep_add_fuzzer(fuzz_proto SOURCES fuzz_proto.cpp DEPS mapkeep_proto SEEDS proto)
mapkeep_add_fuzzer(fuzz_blob SOURCES fuzz_blob.cpp DEPS mapkeep_storage mapkeep_proto SEEDS blob)
mapkeep_add_fuzzer(fuzz_place_db SOURCES fuzz_place_db.cpp DEPS mapkeep_place SEEDS place_db)
# ROS 2 bags (issue 23): MCAP, rosbag2 sqlite3 and CDR.
mapkeep_add_fuzzer(fuzz_mcap SOURCES fuzz_mcap.cpp DEPS mapkeep_io SEEDS mcap)
mapkeep_add_fuzzer(fuzz_db3 SOURCES fuzz_db3.cpp DEPS mapkeep_bag SEEDS db3)
mapkeep_add_fuzzer(fuzz_cdr SOURCES fuzz_cdr.cpp DEPS mapkeep_io SEEDS cdr)

# Valid seeds from mapkeep's own encoders (LAS, tile blobs, place db); run_fuzzer.sh uses it.
mapkeep_add_executable(fuzz_seed_gen SOURCES fuzz_seed_gen.cpp DEPS mapkeep_storage mapkeep_place)
foreach(t fuzz_las fuzz_blob fuzz_place_db)
  if(TARGET ${t} AND TARGET fuzz_seed_gen)
    add_dependencies(${t} fuzz_seed_gen)
  endif()
endforeach()
# Valid bags and messages from the test bag writer (tests/io/bag_writer.cpp).
mapkeep_add_executable(fuzz_bag_seed_gen SOURCES fuzz_bag_seed_gen.cpp ../io/bag_writer.cpp
  DEPS mapkeep_common SQLite::SQLite3 PkgConfig::ZSTD PkgConfig::LZ4)
foreach(t fuzz_mcap fuzz_db3 fuzz_cdr)
  if(TARGET ${t} AND TARGET fuzz_bag_seed_gen)
    add_dependencies(${t} fuzz_bag_seed_gen)
  endif()
endforeach()
