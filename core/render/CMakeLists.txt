mapkeep_add_library(mapkeep_render
  SOURCES bev_render.cpp
  DEPS mapkeep_common mapkeep_opencv)
