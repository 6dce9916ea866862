mapkeep_add_library(mapkeep_change
  SOURCES voxelize.cpp observation.cpp voxel_change.cpp
  DEPS mapkeep_common)
