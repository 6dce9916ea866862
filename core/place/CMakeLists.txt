mapkeep_add_library(mapkeep_place
  SOURCES dom.cpp descriptor.cpp place_db.cpp learned_encoder.cpp locate.cpp
  DEPS mapkeep_common mapkeep_align mapkeep_opencv)
