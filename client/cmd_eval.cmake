# mapkeep evaluate (core/eval). Needs the io module for reading files; the --states mode needs
# io's session reader (session.cpp), compiled in only once mapkeep_io has it.
if(TARGET mapkeep_io AND TARGET mapkeep_eval)
  list(APPEND MAPKEEP_CLIENT_SOURCES cmd_evaluate.cpp)
  list(APPEND MAPKEEP_CLIENT_DEPS mapkeep_eval mapkeep_io mapkeep_render)
  get_target_property(_mapkeep_io_sources mapkeep_io SOURCES)
  if("session.cpp" IN_LIST _mapkeep_io_sources)
    set_source_files_properties(cmd_evaluate.cpp PROPERTIES COMPILE_DEFINITIONS MAPKEEP_HAVE_IO_SESSION=1)
  endif()
endif()
