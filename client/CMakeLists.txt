# The mapkeep CLI. Each command is one cmd_<name>.cpp that registers itself (client/cli.h);
# a module adds its commands in client/cmd_<module>.cmake (appending to the two lists below),
# so parallel work never edits this file.
set(MAPKEEP_CLIENT_SOURCES main.cpp cli.cpp)
set(MAPKEEP_CLIENT_DEPS mapkeep_common nlohmann_json::nlohmann_json CLI11::CLI11)
foreach(part io sim eval store align persistence change process remote locate daemon)
  include(${CMAKE_CURRENT_SOURCE_DIR}/cmd_${part}.cmake OPTIONAL)
endforeach()
mapkeep_add_executable(mapkeep SOURCES ${MAPKEEP_CLIENT_SOURCES} DEPS ${MAPKEEP_CLIENT_DEPS})
