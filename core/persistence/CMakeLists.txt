mapkeep_add_library(mapkeep_persistence
  SOURCES dbscan.cpp factor_graph.cpp survival.cpp
  DEPS mapkeep_common)
