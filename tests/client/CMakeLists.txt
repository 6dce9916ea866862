# CLI smoke tests: run the built `mapkeep` binary as a user would.
mapkeep_add_test(client_test
  SOURCES cli_test.cpp
  DEPS mapkeep_io nlohmann_json::nlohmann_json
  TIMEOUT 600)
if(TARGET client_test AND TARGET mapkeep)
  add_dependencies(client_test mapkeep)
endif()
# Region-scoped `process` and `update` (issue 22): simulated site copies, the CLI as a user runs it.
if(TARGET mapkeep_pipeline AND TARGET mapkeep_sim)
  mapkeep_add_test(client_region_test
    SOURCES process_region_test.cpp
    DEPS mapkeep_io mapkeep_pipeline mapkeep_sim mapkeep_test_block_site nlohmann_json::nlohmann_json
    TIMEOUT 900)
  if(TARGET client_region_test AND TARGET mapkeep)
    add_dependencies(client_region_test mapkeep)
  endif()
endif()
