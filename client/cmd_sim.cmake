# mapkeep simulate, mapkeep demo (core/sim).
list(APPEND MAPKEEP_CLIENT_SOURCES cmd_simulate.cpp cmd_demo.cpp)
list(APPEND MAPKEEP_CLIENT_DEPS mapkeep_sim mapkeep_io)
