# The web page's tile renderer at scale (issue 24); included by tests/bench/CMakeLists.txt.
if(TARGET mapkeep_daemon)
  get_target_property(_mapkeep_daemon_defs mapkeep_daemon INTERFACE_COMPILE_DEFINITIONS)
  if("MAPKEEP_DAEMON_HAVE_HTTP=1" IN_LIST _mapkeep_daemon_defs)
    mapkeep_add_executable(web_bench SOURCES web_bench.cpp DEPS mapkeep_daemon mapkeep_storage)
  endif()
endif()
