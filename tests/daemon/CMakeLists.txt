mapkeep_add_test(daemon_test
  SOURCES daemon_test.cpp store_backend_test.cpp daemon_test_util.cpp
  DEPS mapkeep_daemon TIMEOUT 120)
mapkeep_add_test(daemon_crash_test
  SOURCES daemon_crash_test.cpp daemon_test_util.cpp
  DEPS mapkeep_daemon TIMEOUT 120)
add_dependencies(daemon_crash_test mapkeepd)
