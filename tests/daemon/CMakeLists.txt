mapkeep_add_test(daemon_test
  SOURCES daemon_test.cpp store_backend_test.cpp daemon_test_util.cpp
  DEPS mapkeep_daemon TIMEOUT 120)
mapkeep_add_test(daemon_crash_test
  SOURCES daemon_crash_test.cpp daemon_test_util.cpp
  DEPS mapkeep_daemon TIMEOUT 120)
add_dependencies(daemon_crash_test mapkeepd)
if(TARGET mapkeep)
  mapkeep_add_test(daemon_cli_test
    SOURCES cli_remote_test.cpp daemon_test_util.cpp
    DEPS mapkeep_proto TIMEOUT 120)
  add_dependencies(daemon_cli_test mapkeep mapkeepd)
endif()
