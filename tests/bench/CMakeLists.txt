# Benchmarks (built only with -DMAPKEEP_BUILD_BENCH=ON; run them all with scripts/bench).
#
# Convention for every module's benchmark: tests/bench/<module>.cmake defines one executable
# named <something>_bench (mapkeep_add_executable), which accepts `--quick` (small inputs, a
# few minutes at most on 2 cores) and prints a markdown section on stdout. scripts/bench runs
# every *_bench executable it finds in this build directory and concatenates their sections
# after mapkeep_bench's own (evaluation, baselines, real data, scale sweep).

# Baselines shared by the benchmarks (union, replace, LT-mapper-like set difference, PCL's
# octree change detector). They live here, not in the product.
mapkeep_add_library(mapkeep_bench_baselines
  SOURCES baselines.cpp
  DEPS mapkeep_common mapkeep_pcl)

set(MAPKEEP_BENCH_DEPS mapkeep_eval mapkeep_bench_baselines)
set(MAPKEEP_BENCH_DEFS "")
foreach(module io sim)  # the modules mapkeep_bench calls today
  if(TARGET mapkeep_${module})
    list(APPEND MAPKEEP_BENCH_DEPS mapkeep_${module})
    string(TOUPPER ${module} _up)
    list(APPEND MAPKEEP_BENCH_DEFS MAPKEEP_BENCH_HAVE_${_up}=1)
  endif()
endforeach()
mapkeep_add_executable(mapkeep_bench
  SOURCES bench_main.cpp eval_bench.cpp
  DEPS ${MAPKEEP_BENCH_DEPS})
target_compile_definitions(mapkeep_bench PRIVATE ${MAPKEEP_BENCH_DEFS}
  MAPKEEP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

foreach(part io sim storage align persistence change pipeline daemon multinode place heldout web throughput)
  include(${CMAKE_CURRENT_SOURCE_DIR}/${part}.cmake OPTIONAL)
endforeach()
