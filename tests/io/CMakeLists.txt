mapkeep_add_test(io_test
  SOURCES cloud_io_test.cpp session_test.cpp las_test.cpp robustness_test.cpp
          export_test.cpp trajectory_test.cpp
  DEPS mapkeep_io)

# ROS 2 bags (issue 23): CDR, MCAP and rosbag2 sqlite3 readers against the test bag writer.
mapkeep_add_test(bag_test
  SOURCES bag_writer.cpp cdr_test.cpp mcap_test.cpp rosbag_test.cpp
  DEPS mapkeep_io mapkeep_bag SQLite::SQLite3 PkgConfig::ZSTD PkgConfig::LZ4)

# bag -> import-bag -> upload through a real mapkeepd, against the same session uploaded as a
# directory (needs both binaries).
if(TARGET mapkeep AND TARGET mapkeepd)
  mapkeep_add_test(bag_upload_test
    SOURCES bag_upload_test.cpp bag_writer.cpp
    DEPS mapkeep_io nlohmann_json::nlohmann_json SQLite::SQLite3 PkgConfig::ZSTD PkgConfig::LZ4 TIMEOUT 120)
  if(TARGET bag_upload_test)
    add_dependencies(bag_upload_test mapkeep mapkeepd)
  endif()
endif()
