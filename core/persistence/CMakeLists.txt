mapkeep_add_library(mapkeep_persistence
  SOURCES dbscan.cpp factor_graph.cpp
  DEPS mapkeep_common)
