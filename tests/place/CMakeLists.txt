mapkeep_add_test(place_test
  SOURCES dom_test.cpp descriptor_test.cpp place_db_test.cpp learned_encoder_test.cpp locate_test.cpp
  DEPS mapkeep_place)
mapkeep_add_test(place_sim_test
  SOURCES locate_sim_test.cpp
  DEPS mapkeep_place mapkeep_sim)
mapkeep_add_test(place_store_test
  SOURCES place_store_test.cpp
  DEPS mapkeep_storage_place)
