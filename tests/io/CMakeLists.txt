mapkeep_add_test(io_test
  SOURCES cloud_io_test.cpp session_test.cpp json_lite_test.cpp las_test.cpp robustness_test.cpp
  DEPS mapkeep_io)
