# The store-URI grammar shared by every --map/--prior/--session (client/map_source.h), and
# `mapkeep update` (client/cmd_update.cpp): mapkeepd's job runner (daemon/backend_factory.h)
# run on a local store, so the client links the daemon library for exactly that code.
if(TARGET mapkeep_storage_json)
  list(APPEND MAPKEEP_CLIENT_SOURCES map_source.cpp)
endif()
if(TARGET mapkeep_daemon)
  list(APPEND MAPKEEP_CLIENT_SOURCES cmd_update.cpp)
  list(APPEND MAPKEEP_CLIENT_DEPS mapkeep_daemon)
endif()
