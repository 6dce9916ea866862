# mapkeep process (core/pipeline) and mapkeep render (core/render).
if(TARGET mapkeep_pipeline AND TARGET mapkeep_io)
  list(APPEND MAPKEEP_CLIENT_SOURCES cmd_process.cpp)
  list(APPEND MAPKEEP_CLIENT_DEPS mapkeep_pipeline mapkeep_io)
endif()
if(TARGET mapkeep_io AND TARGET mapkeep_render)
  list(APPEND MAPKEEP_CLIENT_SOURCES cmd_render.cpp)
  list(APPEND MAPKEEP_CLIENT_DEPS mapkeep_io mapkeep_render)
endif()
