# storage: the versioned map store (docs/storage_format.md). Links SQLite, libpq (the PostgreSQL
# metadata store of multi-node deployments) and zstd; no zmq, no spdlog, no json.
mapkeep_add_library(mapkeep_storage
  SOURCES hash.cpp env.cpp blob_format.cpp blob_store.cpp sqlite_metadata.cpp pg_metadata.cpp map_store.cpp
  DEPS mapkeep_common SQLite::SQLite3 PkgConfig::LIBPQ PkgConfig::ZSTD Threads::Threads)

# The verbs as JSON documents (protocol reply schemas), for the CLI and the daemon.
mapkeep_add_library(mapkeep_storage_json
  SOURCES store_json.cpp
  DEPS mapkeep_storage nlohmann_json::nlohmann_json)

# The place database kept as a version's attachment (core/place), for `mapkeep locate` and the
# daemon's pipeline runner.
if(TARGET mapkeep_place)
  mapkeep_add_library(mapkeep_storage_place
    SOURCES place_db.cpp
    DEPS mapkeep_storage mapkeep_place)
endif()
