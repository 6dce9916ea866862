# daemon_bench: mapkeepd under load (50 clients polling job status while a job runs: median and
# p99 latency) and upload throughput over loopback against a raw ZeroMQ transfer of the same
# bytes. Included by tests/bench/CMakeLists.txt.
if(TARGET mapkeep_daemon)
  mapkeep_add_executable(daemon_bench SOURCES daemon_bench.cpp DEPS mapkeep_daemon mapkeep_test_slow_runner)
endif()
