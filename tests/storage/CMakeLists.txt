mapkeep_add_test(storage_test
  SOURCES blob_format_test.cpp map_store_test.cpp
  DEPS mapkeep_storage)
# The kill -9 test forks children that commit in a loop and SIGKILLs them.
mapkeep_add_test(storage_crash_test
  SOURCES crash_test.cpp
  DEPS mapkeep_storage
  TIMEOUT 120)
