# mapkeep info (core/io).
list(APPEND MAPKEEP_CLIENT_SOURCES cmd_info.cpp)
list(APPEND MAPKEEP_CLIENT_DEPS mapkeep_io)
