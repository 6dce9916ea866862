mapkeep_add_test(io_test
  SOURCES cloud_io_test.cpp
  DEPS mapkeep_io)
