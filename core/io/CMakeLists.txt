# core/io: file formats. nlohmann-json (session.json), zstd and lz4 (MCAP chunks) are data
# libraries, allowed here; never SQLite (rosbag2 .db3 is read in client/bag_db3.cpp).
pkg_check_modules(LZ4 REQUIRED IMPORTED_TARGET GLOBAL liblz4)
mapkeep_add_library(mapkeep_io
  SOURCES file_util.cpp decode.cpp encode.cpp lzf.cpp pcd.cpp ply.cpp kitti.cpp las.cpp
          cloud_io.cpp session.cpp cdr.cpp mcap.cpp rosbag.cpp trajectory.cpp autoware.cpp
  DEPS mapkeep_common nlohmann_json::nlohmann_json PkgConfig::ZSTD PkgConfig::LZ4)
