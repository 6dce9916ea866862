# multinode_bench: jobs per hour of 1, 2 and 3 mapkeepd nodes on a private PostgreSQL + a shared
# blob directory, and queue-claim latency under 50 polling clients (issue 25). Included by
# tests/bench/CMakeLists.txt; also a ctest entry labelled `bench` (not in the default set).
if(TARGET mapkeep_daemon AND TARGET mapkeep_test_pg)
  mapkeep_add_executable(multinode_bench
    SOURCES multinode_bench.cpp ${PROJECT_SOURCE_DIR}/tests/daemon/daemon_test_util.cpp
            ${PROJECT_SOURCE_DIR}/tests/daemon/daemon_process.cpp
    DEPS mapkeep_daemon mapkeep_test_pg mapkeep_test_support)
  add_dependencies(multinode_bench mapkeepd)
  add_test(NAME multinode_bench COMMAND multinode_bench --quick)
  set_tests_properties(multinode_bench PROPERTIES LABELS "bench" TIMEOUT 900)
endif()
