# mapkeep_align: multi-view projection (LLMF) coarse alignment, GICP fine alignment, quality
# gate. No PCL: GICP is mapkeep's own (gicp.cpp); PCL's stays a baseline in tests/bench.
mapkeep_add_library(mapkeep_align
  SOURCES gicp.cpp projection.cpp ransac.cpp aligner.cpp
  DEPS mapkeep_common mapkeep_render mapkeep_opencv)
