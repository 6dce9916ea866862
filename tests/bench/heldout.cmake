# heldout_bench (issue 21): the town family's held-out seeds (core/sim/README.md), 4 epochs
# chained through the pipeline, labelled and unlabelled, beside union / replace / set difference
# / ray carving; delta precision / recall and the five-class confusion.
if(TARGET mapkeep_pipeline AND TARGET mapkeep_sim AND TARGET mapkeep_eval AND TARGET mapkeep_bench_baselines)
  mapkeep_add_executable(heldout_bench SOURCES heldout_bench.cpp
    DEPS mapkeep_pipeline mapkeep_sim mapkeep_eval mapkeep_bench_baselines)
endif()
