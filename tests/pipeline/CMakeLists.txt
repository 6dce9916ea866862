mapkeep_add_test(pipeline_test
  SOURCES process_test.cpp
  DEPS mapkeep_pipeline mapkeep_sim mapkeep_eval)
