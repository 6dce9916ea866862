mapkeep_add_test(sim_test
  SOURCES simulator_test.cpp
  DEPS mapkeep_sim mapkeep_io)
mapkeep_add_test(town_test
  SOURCES town_test.cpp
  DEPS mapkeep_sim mapkeep_io)
