# The soak test (issue 10): mapkeepd under mixed load with random kill -9 (tests/soak/soak.cpp).
# `scripts/soak` runs it for 10 minutes (label soak, not in the default test command); a
# 40-second smoke with more frequent kills is part of the default suite.
if(NOT TARGET mapkeep_daemon OR NOT TARGET mapkeepd_testnode OR NOT TARGET mapkeep_storage)
  return()
endif()
mapkeep_add_executable(mapkeep_soak
  SOURCES soak.cpp ../daemon/daemon_test_util.cpp
  DEPS mapkeep_daemon mapkeep_proto mapkeep_storage)
if(NOT TARGET mapkeep_soak)
  return()
endif()
add_dependencies(mapkeep_soak mapkeepd_testnode)  # mapkeepd + the slow runner double
add_test(NAME soak_smoke
  COMMAND mapkeep_soak --seconds 40 --clients 2 --kill-min 3 --kill-max 8 --seed 3
          --daemon $<TARGET_FILE:mapkeepd_testnode>)
set_tests_properties(soak_smoke PROPERTIES LABELS "daemon;soak_smoke" TIMEOUT 400)
set(MAPKEEP_SOAK_SECONDS 600 CACHE STRING "duration of the soak ctest (label soak)")
add_test(NAME soak
  COMMAND mapkeep_soak --seconds ${MAPKEEP_SOAK_SECONDS} --clients 3 --kill-min 5 --kill-max 25
          --rss-csv ${CMAKE_CURRENT_BINARY_DIR}/soak_rss.csv --report ${CMAKE_CURRENT_BINARY_DIR}/soak_report.json
          --daemon $<TARGET_FILE:mapkeepd_testnode>)
set_tests_properties(soak PROPERTIES LABELS soak TIMEOUT 3600)
