# Compile settings applied per target (never through global CMAKE_CXX_FLAGS edits).

if(MAPKEEP_USE_LLD)
  include(CheckLinkerFlag)
  check_linker_flag(CXX "-fuse-ld=lld" MAPKEEP_HAVE_LLD)
endif()

# mapkeep_warnings: warnings on, errors for our own code.
add_library(mapkeep_warnings INTERFACE)
target_compile_options(mapkeep_warnings INTERFACE
  -Wall -Wextra -Wpedantic $<$<CXX_COMPILER_ID:GNU>:-Wshadow=local> -Wnon-virtual-dtor -Wcast-align -Wunused
  -Woverloaded-virtual -Wnull-dereference -Wimplicit-fallthrough
  $<$<BOOL:${MAPKEEP_WERROR}>:-Werror>)
if(MAPKEEP_HAVE_LLD)
  target_link_options(mapkeep_warnings INTERFACE -fuse-ld=lld)
endif()
if(MAPKEEP_SANITIZE_ADDRESS)
  target_compile_options(mapkeep_warnings INTERFACE -fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  target_link_options(mapkeep_warnings INTERFACE -fsanitize=address,undefined)
endif()
if(MAPKEEP_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "MAPKEEP_FUZZ needs clang (libFuzzer): configure with CXX=clang++ CC=clang")
  endif()
  target_compile_options(mapkeep_warnings INTERFACE
    -fsanitize=fuzzer-no-link,address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  target_link_options(mapkeep_warnings INTERFACE -fsanitize=address,undefined)
endif()
if(MAPKEEP_SANITIZE_THREAD)
  target_compile_options(mapkeep_warnings INTERFACE -fsanitize=thread -fno-omit-frame-pointer)
  target_link_options(mapkeep_warnings INTERFACE -fsanitize=thread)
endif()

option(MAPKEEP_STRICT "Fail configure when a listed source file is missing (CI); otherwise the
  target is skipped with a warning so that work in progress elsewhere never blocks a build" OFF)

# mapkeep_sources_exist(OUT sources...): TRUE when every listed source exists.
function(mapkeep_sources_exist out name)
  foreach(src ${ARGN})
    if(NOT IS_ABSOLUTE ${src})
      set(src ${CMAKE_CURRENT_SOURCE_DIR}/${src})
    endif()
    if(NOT EXISTS ${src})
      if(MAPKEEP_STRICT)
        message(FATAL_ERROR "${name}: source ${src} does not exist")
      endif()
      message(WARNING "skipping target ${name}: source ${src} does not exist (yet)")
      set(${out} FALSE PARENT_SCOPE)
      return()
    endif()
  endforeach()
  set(${out} TRUE PARENT_SCOPE)
endfunction()

# mapkeep_add_library(NAME SOURCES ... [DEPS ...]): a static library rooted at the repo so that
# includes read "core/io/pcd.h".
function(mapkeep_add_library name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS" ${ARGN})
  mapkeep_sources_exist(ok ${name} ${ARG_SOURCES})
  if(NOT ok OR NOT ARG_SOURCES)
    return()
  endif()
  add_library(${name} STATIC ${ARG_SOURCES})
  target_include_directories(${name} PUBLIC ${PROJECT_SOURCE_DIR})
  target_link_libraries(${name} PUBLIC ${ARG_DEPS} PRIVATE mapkeep_warnings)
  set_target_properties(${name} PROPERTIES POSITION_INDEPENDENT_CODE ON)
endfunction()

# mapkeep_add_executable(NAME SOURCES ... [DEPS ...])
function(mapkeep_add_executable name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS" ${ARGN})
  mapkeep_sources_exist(ok ${name} ${ARG_SOURCES})
  if(NOT ok)
    return()
  endif()
  add_executable(${name} ${ARG_SOURCES})
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS} mapkeep_warnings)
endfunction()
