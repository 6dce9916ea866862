mapkeep_add_test(eval_test SOURCES metrics_test.cpp DEPS mapkeep_eval)
