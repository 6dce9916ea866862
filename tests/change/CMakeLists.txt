mapkeep_add_test(change_test
  SOURCES voxel_change_test.cpp image_change_test.cpp scan_views_io_test.cpp
  DEPS mapkeep_change)
