# throughput_bench (issue 22): real-time factor of one upload end to end (pipeline::RunProcess +
# the writes of `mapkeep process`) and per stage, 32/64/128 beams x 60/600/6000 scans, with and
# without initial guess, a map-size sweep, beside the ray-carving and set-difference baselines.
if(TARGET mapkeep_pipeline AND TARGET mapkeep_sim AND TARGET mapkeep_io AND TARGET mapkeep_bench_baselines)
  mapkeep_add_executable(throughput_bench SOURCES throughput_bench.cpp
    DEPS mapkeep_pipeline mapkeep_sim mapkeep_io mapkeep_bench_baselines)
  # Smoke run (10 scans, 1x/4x sweep, both baselines): every code path once. It takes < 20 s on
  # 2 idle cores, so it carries no `bench` label and stays in the default set
  # (scripts/test's -LE 'bench|fuzz|soak' keeps it); the full run is `throughput_bench`.
  if(TARGET throughput_bench)
    add_test(NAME throughput_bench_smoke COMMAND throughput_bench --smoke)
    set_tests_properties(throughput_bench_smoke PROPERTIES LABELS "throughput_smoke" TIMEOUT 300)
  endif()
endif()
