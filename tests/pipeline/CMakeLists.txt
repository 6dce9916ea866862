mapkeep_add_test(pipeline_test
  SOURCES process_test.cpp
  DEPS mapkeep_pipeline mapkeep_sim mapkeep_eval mapkeep_test_block_site)
mapkeep_add_test(pipeline_locate_test
  SOURCES locate_pipeline_test.cpp
  DEPS mapkeep_pipeline mapkeep_sim)
mapkeep_add_test(pipeline_prior_session_test
  SOURCES prior_session_test.cpp
  DEPS mapkeep_pipeline)
mapkeep_add_test(pipeline_real_session_test
  SOURCES real_session_test.cpp
  DEPS mapkeep_pipeline mapkeep_io)
mapkeep_add_test(pipeline_stream_test
  SOURCES stream_test.cpp
  DEPS mapkeep_pipeline mapkeep_sim mapkeep_test_block_site)
