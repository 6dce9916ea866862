# io_bench: read/write throughput of the point-cloud formats (core/io).
if(TARGET mapkeep_io)
  mapkeep_add_executable(io_bench SOURCES io_bench.cpp DEPS mapkeep_io)
endif()
