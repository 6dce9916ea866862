mapkeep_add_test(align_test
  SOURCES projection_test.cpp ransac_test.cpp gicp_test.cpp aligner_test.cpp align_test_util.cpp
  DEPS mapkeep_align mapkeep_io mapkeep_sim
  TIMEOUT 600)
