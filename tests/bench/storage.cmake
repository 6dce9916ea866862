# Map-store benchmark (issue 4); included by tests/bench/CMakeLists.txt.
if(TARGET mapkeep_storage AND TARGET mapkeep_io)
  mapkeep_add_executable(storage_bench
    SOURCES storage_bench.cpp
    DEPS mapkeep_storage mapkeep_io)
endif()
