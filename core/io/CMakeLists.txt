mapkeep_add_library(mapkeep_io
  SOURCES file_util.cpp decode.cpp encode.cpp lzf.cpp pcd.cpp ply.cpp kitti.cpp las.cpp
          cloud_io.cpp json_lite.cpp session.cpp
  DEPS mapkeep_common)
