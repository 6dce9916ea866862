mapkeep_add_test(common_test
  SOURCES allocator_test.cpp cloud_test.cpp transform_test.cpp voxel_hash_test.cpp kdtree_test.cpp
  DEPS mapkeep_common)
