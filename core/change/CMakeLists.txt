# mapkeep_change: semantic voxel change detection (ProbPer-LiLo VI) and the image-based detector
# (LLMF; OpenCV only inside image_change.cpp, projections from mapkeep_align).
mapkeep_add_library(mapkeep_change
  SOURCES voxelize.cpp observation.cpp scan_views_io.cpp voxel_change.cpp image_change.cpp
  DEPS mapkeep_common mapkeep_align mapkeep_opencv)
