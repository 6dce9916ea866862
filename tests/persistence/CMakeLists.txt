mapkeep_add_test(persistence_test
  SOURCES dbscan_test.cpp factor_graph_test.cpp survival_test.cpp persistence_test.cpp objects_test.cpp
  DEPS mapkeep_persistence)
