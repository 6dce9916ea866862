# mapkeep_sim: procedural sites, ray-casting LiDAR, ground truth (core/sim/simulator.h).
# Session directories are written through core/io (io::WriteSession).
mapkeep_add_library(mapkeep_sim
  SOURCES world.cpp town.cpp raycast.cpp lidar.cpp ground_truth.cpp
  DEPS mapkeep_common mapkeep_io)
