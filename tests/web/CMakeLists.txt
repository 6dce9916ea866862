# The web page and the first run (issue 24).
#   web_test:         the HTTP server in-process (config, tiles' pixels, /api documents, tokens)
#   web_browser_test: headless Chromium against a real mapkeepd with a simulated site, and
#                     `mapkeep update` on a local store against the same sessions
#   first_run_test:   the README's "Operating a fleet" lines, run literally
if(NOT TARGET mapkeep_daemon)
  return()
endif()
get_target_property(_mapkeep_daemon_defs mapkeep_daemon INTERFACE_COMPILE_DEFINITIONS)
if("MAPKEEP_DAEMON_HAVE_HTTP=1" IN_LIST _mapkeep_daemon_defs)
  mapkeep_add_test(web_test
    SOURCES http_test.cpp
    DEPS mapkeep_daemon mapkeep_opencv PkgConfig::CPP_HTTPLIB TIMEOUT 120)
endif()
if(TARGET mapkeep AND TARGET mapkeepd)
  mapkeep_add_test(web_browser_test
    SOURCES browser_test.cpp web_test_util.cpp
    DEPS mapkeep_io mapkeep_opencv nlohmann_json::nlohmann_json TIMEOUT 600)
  add_dependencies(web_browser_test mapkeep mapkeepd)
  mapkeep_add_test(first_run_test
    SOURCES first_run_test.cpp web_test_util.cpp
    DEPS mapkeep_common TIMEOUT 600)
  add_dependencies(first_run_test mapkeep mapkeepd)
endif()
