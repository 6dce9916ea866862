# daemon: mapkeepd — ZeroMQ front end, event publisher, persistent job queue, workers
# (docs/protocol.md), over the map store (store_backend.cpp: storage/ and core/io are needed).
option(MAPKEEP_DAEMON_PIPELINE "mapkeepd runs core/pipeline jobs (runner \"pipeline\")" ON)
if(NOT TARGET mapkeep_storage_json OR NOT TARGET mapkeep_io)
  message(STATUS "mapkeepd not built: it needs storage/ and core/io")
  return()
endif()
set(MAPKEEP_DAEMON_SOURCES config.cpp fs_util.cpp backend.cpp uploads.cpp runner.cpp server.cpp backend_factory.cpp
    store_backend.cpp daemon_main.cpp)
set(MAPKEEP_DAEMON_DEPS mapkeep_proto spdlog::spdlog Threads::Threads mapkeep_storage_json mapkeep_storage mapkeep_io)
set(MAPKEEP_DAEMON_HAVE_STORE ON)
if(TARGET mapkeep_pipeline AND MAPKEEP_DAEMON_PIPELINE)
  list(APPEND MAPKEEP_DAEMON_DEPS mapkeep_pipeline mapkeep_storage_place)
  set(MAPKEEP_DAEMON_HAVE_PIPELINE ON)
endif()
# The operator's web page (daemon/http_server.h): cpp-httplib from Debian (libcpp-httplib-dev),
# with the page's files (daemon/web/) embedded into a generated .cpp. It needs the map store
# (tiles are rendered from it) and core/render.
pkg_check_modules(CPP_HTTPLIB IMPORTED_TARGET GLOBAL cpp-httplib)
if(CPP_HTTPLIB_FOUND AND MAPKEEP_DAEMON_HAVE_STORE AND TARGET mapkeep_render)
  set(MAPKEEP_WEB_FILES ${CMAKE_CURRENT_SOURCE_DIR}/web/index.html ${CMAKE_CURRENT_SOURCE_DIR}/web/app.js
      ${CMAKE_CURRENT_SOURCE_DIR}/web/app.css)
  string(REPLACE ";" "|" _mapkeep_web_files "${MAPKEEP_WEB_FILES}")
  add_custom_command(OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/web_assets.cpp
    COMMAND ${CMAKE_COMMAND} -DOUT=${CMAKE_CURRENT_BINARY_DIR}/web_assets.cpp "-DFILES=${_mapkeep_web_files}"
            -P ${CMAKE_CURRENT_SOURCE_DIR}/web/embed.cmake
    DEPENDS ${MAPKEEP_WEB_FILES} ${CMAKE_CURRENT_SOURCE_DIR}/web/embed.cmake
    COMMENT "Embedding the web page (daemon/web)" VERBATIM)
  list(APPEND MAPKEEP_DAEMON_SOURCES http_server.cpp http_tiles.cpp)
  list(APPEND MAPKEEP_DAEMON_DEPS PkgConfig::CPP_HTTPLIB mapkeep_render)
  set(MAPKEEP_DAEMON_HAVE_HTTP ON)
elseif(MAPKEEP_STRICT AND NOT CPP_HTTPLIB_FOUND)
  message(FATAL_ERROR "cpp-httplib not found: install libcpp-httplib-dev (scripts/setup does)")
endif()
mapkeep_add_library(mapkeep_daemon SOURCES ${MAPKEEP_DAEMON_SOURCES} DEPS ${MAPKEEP_DAEMON_DEPS})
if(MAPKEEP_DAEMON_HAVE_HTTP AND TARGET mapkeep_daemon)
  target_sources(mapkeep_daemon PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/web_assets.cpp)  # generated above
  target_compile_definitions(mapkeep_daemon PUBLIC MAPKEEP_DAEMON_HAVE_HTTP=1)
endif()
if(MAPKEEP_DAEMON_HAVE_PIPELINE)
  target_compile_definitions(mapkeep_daemon PRIVATE MAPKEEP_DAEMON_HAVE_PIPELINE=1)
endif()
mapkeep_add_executable(mapkeepd SOURCES main.cpp DEPS mapkeep_daemon)
