mapkeep_add_test(change_test
  SOURCES voxel_change_test.cpp image_change_test.cpp
  DEPS mapkeep_change)
