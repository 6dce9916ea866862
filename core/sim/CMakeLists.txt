# mapkeep_sim: procedural sites, ray-casting LiDAR, ground truth (core/sim/simulator.h).
mapkeep_add_library(mapkeep_sim
  SOURCES world.cpp raycast.cpp lidar.cpp ground_truth.cpp
  DEPS mapkeep_common)
# Session directories are written through core/io once its session writer exists; until then a
# small built-in writer of the same format is used.
if(TARGET mapkeep_io AND EXISTS ${PROJECT_SOURCE_DIR}/core/io/session.cpp)
  target_link_libraries(mapkeep_sim PUBLIC mapkeep_io)
  target_compile_definitions(mapkeep_sim PRIVATE MAPKEEP_SIM_USE_IO_SESSION)
endif()
