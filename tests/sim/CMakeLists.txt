mapkeep_add_test(sim_test
  SOURCES simulator_test.cpp
  DEPS mapkeep_sim mapkeep_io)
