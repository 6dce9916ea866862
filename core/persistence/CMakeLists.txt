mapkeep_add_library(mapkeep_persistence
  SOURCES dbscan.cpp factor_graph.cpp survival.cpp history.cpp objects.cpp persistence.cpp
  DEPS mapkeep_common)
