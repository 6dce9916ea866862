# mapkeep locate (core/place).
list(APPEND MAPKEEP_CLIENT_SOURCES cmd_locate.cpp)
list(APPEND MAPKEEP_CLIENT_DEPS mapkeep_place mapkeep_io mapkeep_storage mapkeep_storage_place)
