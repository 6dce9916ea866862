# CLI smoke tests: run the built `mapkeep` binary as a user would.
mapkeep_add_test(client_test
  SOURCES cli_test.cpp
  DEPS mapkeep_io nlohmann_json::nlohmann_json
  TIMEOUT 600)
if(TARGET client_test AND TARGET mapkeep)
  add_dependencies(client_test mapkeep)
endif()
