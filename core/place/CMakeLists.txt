mapkeep_add_library(mapkeep_place
  SOURCES dom.cpp descriptor.cpp place_db.cpp
  DEPS mapkeep_common)
