mapkeep_add_test(sim_test
  SOURCES simulator_test.cpp
  DEPS mapkeep_sim)
# Read-back through core/io once its session reader exists.
if(TARGET mapkeep_io AND EXISTS ${PROJECT_SOURCE_DIR}/core/io/session.cpp)
  target_link_libraries(sim_test PRIVATE mapkeep_io)
  target_compile_definitions(sim_test PRIVATE MAPKEEP_SIM_TEST_HAVE_IO_SESSION)
endif()
