# map_store_test and region_commit_test run on SQLite and on a private PostgreSQL
# (store_backends.h); pg_metadata_test what only PostgreSQL has (leases, gc marks).
mapkeep_add_test(storage_test
  SOURCES blob_format_test.cpp blob_store_test.cpp map_store_test.cpp region_commit_test.cpp store_backends.cpp pg_metadata_test.cpp
  DEPS mapkeep_storage mapkeep_test_pg)
# The kill -9 test forks children that commit in a loop and SIGKILLs them.
mapkeep_add_test(storage_crash_test
  SOURCES crash_test.cpp
  DEPS mapkeep_storage
  TIMEOUT 120)
# CLI smoke test: runs the built mapkeep binary on a local store.
if(TARGET mapkeep AND TARGET mapkeep_io AND TARGET mapkeep_storage_json)
  mapkeep_add_test(storage_cli_test
    SOURCES cli_test.cpp
    DEPS mapkeep_io nlohmann_json::nlohmann_json)
  add_dependencies(storage_cli_test mapkeep)
endif()
