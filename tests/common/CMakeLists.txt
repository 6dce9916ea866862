mapkeep_add_test(common_test
  SOURCES allocator_test.cpp cloud_test.cpp transform_test.cpp voxel_hash_test.cpp kdtree_test.cpp
  DEPS mapkeep_common)
# A process that tunes its allocator as mapkeep's main() does (allocator_test runs it).
mapkeep_add_executable(hugepages_probe SOURCES hugepages_probe.cpp DEPS mapkeep_common)
if(TARGET common_test AND TARGET hugepages_probe)
  add_dependencies(common_test hugepages_probe)
  target_compile_definitions(common_test PRIVATE MAPKEEP_HUGEPAGES_PROBE="$<TARGET_FILE:hugepages_probe>")
endif()
