# mapkeep_pipeline: ingest -> align -> session map -> persistence -> change -> update, stage by
# stage callable (the offline `mapkeep process` and the daemon's workers run the same code).
mapkeep_add_library(mapkeep_pipeline
  SOURCES process.cpp region.cpp
  DEPS mapkeep_common mapkeep_io mapkeep_align mapkeep_persistence mapkeep_change mapkeep_place)
