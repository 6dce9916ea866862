# Map-store verbs (issue 4): maps, create-map, versions, show, export, diff, history, rollback,
# tag (through MapService, local or remote) and fsck, gc, import (local store only).
# export --format las|autoware (issue 23): cmd_export.cpp.
if(TARGET mapkeep_storage_json AND TARGET mapkeep_io)
  list(APPEND MAPKEEP_CLIENT_SOURCES cmd_store_query.cpp cmd_store_admin.cpp local_service.cpp
       map_service.cpp cmd_export.cpp)
  list(APPEND MAPKEEP_CLIENT_DEPS mapkeep_storage_json mapkeep_storage mapkeep_io)
endif()
