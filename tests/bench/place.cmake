# Place recognition benchmark (issue 9); included by tests/bench/CMakeLists.txt.
mapkeep_add_executable(place_bench
  SOURCES place_bench.cpp scan_context.cpp
  DEPS mapkeep_place mapkeep_sim)
