# sim_bench: simulator speed (core/sim): block and campus epochs (world, scans, static surface
# with observability, changed surfaces, writing), thread scaling, grid vs brute-force ray casting.
if(TARGET mapkeep_sim)
  mapkeep_add_executable(sim_bench SOURCES sim_bench.cpp DEPS mapkeep_sim mapkeep_io)
endif()
