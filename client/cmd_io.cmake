# mapkeep info (core/io).
list(APPEND MAPKEEP_CLIENT_SOURCES cmd_info.cpp)
list(APPEND MAPKEEP_CLIENT_DEPS mapkeep_io)
# ROS 2 bags (issue 23): the sqlite3 .db3 reader links SQLite, so it lives here, not in core/io;
# a library so that the tests and the fuzz target link it too. import-bag, import-session.
mapkeep_add_library(mapkeep_bag SOURCES bag_db3.cpp DEPS mapkeep_io SQLite::SQLite3)
list(APPEND MAPKEEP_CLIENT_SOURCES cmd_import_bag.cpp)
list(APPEND MAPKEEP_CLIENT_DEPS mapkeep_bag)
