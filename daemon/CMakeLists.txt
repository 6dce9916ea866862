# daemon: mapkeepd — ZeroMQ front end, event publisher, persistent job queue, workers
# (docs/protocol.md). The map-store backend (store_backend.cpp) is built when storage/ exists.
set(MAPKEEP_DAEMON_SOURCES config.cpp fs_util.cpp dir_backend.cpp uploads.cpp runner.cpp server.cpp backend_factory.cpp)
set(MAPKEEP_DAEMON_DEPS mapkeep_proto spdlog::spdlog Threads::Threads)
if(TARGET mapkeep_storage AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/store_backend.cpp)
  list(APPEND MAPKEEP_DAEMON_SOURCES store_backend.cpp)
  list(APPEND MAPKEEP_DAEMON_DEPS mapkeep_storage)
  set(MAPKEEP_DAEMON_HAVE_STORE ON)
endif()
mapkeep_add_library(mapkeep_daemon SOURCES ${MAPKEEP_DAEMON_SOURCES} DEPS ${MAPKEEP_DAEMON_DEPS})
if(MAPKEEP_DAEMON_HAVE_STORE)
  target_compile_definitions(mapkeep_daemon PRIVATE MAPKEEP_DAEMON_HAVE_STORE=1)
endif()
mapkeep_add_executable(mapkeepd SOURCES main.cpp DEPS mapkeep_daemon)
