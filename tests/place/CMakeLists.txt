mapkeep_add_test(place_test
  SOURCES dom_test.cpp descriptor_test.cpp place_db_test.cpp learned_encoder_test.cpp
  DEPS mapkeep_place)
