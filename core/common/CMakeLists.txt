mapkeep_add_library(mapkeep_common
  SOURCES allocator.cpp status.cpp cloud.cpp transform.cpp semantic.cpp voxel_hash.cpp kdtree.cpp
  DEPS Eigen3::Eigen Threads::Threads)
