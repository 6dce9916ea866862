# mapkeep align (core/align): place a session in a map's frame, with the quality gate.
if(TARGET mapkeep_align AND TARGET mapkeep_io)
  list(APPEND MAPKEEP_CLIENT_SOURCES cmd_align.cpp)
  list(APPEND MAPKEEP_CLIENT_DEPS mapkeep_align mapkeep_io mapkeep_render)
endif()
