# persistence_bench: SA/QA/DA and persistent-vehicle retention of core/persistence on simulated
# multi-epoch sites (core/sim), against the naive and geometry-only baselines, plus stage times.
if(TARGET mapkeep_persistence AND TARGET mapkeep_sim AND TARGET mapkeep_eval)
  mapkeep_add_executable(persistence_bench SOURCES persistence_bench.cpp
    DEPS mapkeep_persistence mapkeep_sim mapkeep_eval)
endif()
