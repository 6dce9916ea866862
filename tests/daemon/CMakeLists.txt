# The job runner test double (slow_runner.h) and mapkeepd with it (mapkeepd_testnode): the
# daemon's tests run on the real store; only the runner's stage time is simulated.
mapkeep_add_library(mapkeep_test_slow_runner
  SOURCES slow_runner.cpp
  DEPS mapkeep_daemon)
mapkeep_add_executable(mapkeepd_testnode
  SOURCES mapkeepd_testnode.cpp
  DEPS mapkeep_test_slow_runner)
mapkeep_add_test(daemon_test
  SOURCES daemon_test.cpp store_backend_test.cpp daemon_test_util.cpp
  DEPS mapkeep_daemon mapkeep_test_slow_runner TIMEOUT 120)
mapkeep_add_test(daemon_crash_test
  SOURCES daemon_crash_test.cpp daemon_test_util.cpp daemon_process.cpp
  DEPS mapkeep_daemon TIMEOUT 120)
add_dependencies(daemon_crash_test mapkeepd_testnode)
# Issue 25: 3 mapkeepd nodes on a private PostgreSQL + a shared blob directory, one kill -9.
mapkeep_add_test(daemon_multinode_test
  SOURCES multinode_test.cpp daemon_test_util.cpp daemon_process.cpp
  DEPS mapkeep_daemon mapkeep_test_pg TIMEOUT 180)
add_dependencies(daemon_multinode_test mapkeepd_testnode)
if(TARGET mapkeep)
  add_dependencies(daemon_multinode_test mapkeep)  # fsck of the shared store with the CLI
endif()
if(TARGET mapkeep)
  mapkeep_add_test(daemon_cli_test
    SOURCES cli_remote_test.cpp daemon_test_util.cpp
    DEPS mapkeep_proto TIMEOUT 120)
  add_dependencies(daemon_cli_test mapkeep mapkeepd)
endif()
# Region-scoped pipeline jobs (issue 22): simulated site copies, the job runner in process.
if(TARGET mapkeep_pipeline AND TARGET mapkeep_sim)
  mapkeep_add_test(daemon_region_test
    SOURCES region_job_test.cpp
    DEPS mapkeep_daemon mapkeep_pipeline mapkeep_sim mapkeep_test_block_site TIMEOUT 600)
endif()
