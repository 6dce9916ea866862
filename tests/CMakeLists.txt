find_package(GTest REQUIRED)
include(GoogleTest)

# Shared test helpers (temporary directories, the tests/data path).
mapkeep_add_library(mapkeep_test_support
  SOURCES common/test_support.cpp
  DEPS mapkeep_common GTest::gtest)
target_compile_definitions(mapkeep_test_support PUBLIC
  MAPKEEP_TEST_DATA_DIR="${PROJECT_SOURCE_DIR}/tests/data"
  MAPKEEP_BINARY_DIR="${PROJECT_BINARY_DIR}")

# A private PostgreSQL per test process (initdb + pg_ctl, tests/common/pg_test_server.h).
mapkeep_add_library(mapkeep_test_pg
  SOURCES common/pg_test_server.cpp
  DEPS mapkeep_common)

# The small simulated block site of the region tests (tests/common/block_site.h).
if(TARGET mapkeep_pipeline AND TARGET mapkeep_sim)
  mapkeep_add_library(mapkeep_test_block_site
    SOURCES common/block_site.cpp
    DEPS mapkeep_pipeline mapkeep_sim GTest::gtest)
endif()

# Sanitizer builds run several times slower: scripts/sanitize scales every test's timeout.
set(MAPKEEP_TEST_TIMEOUT_SCALE 1 CACHE STRING "factor applied to every test's TIMEOUT")

# mapkeep_add_test(NAME SOURCES ... DEPS ... [LABELS ...] [TIMEOUT s])
# One binary per module; each TEST() becomes its own ctest entry (discovered before running).
function(mapkeep_add_test name)
  cmake_parse_arguments(ARG "" "TIMEOUT" "SOURCES;DEPS;LABELS" ${ARGN})
  mapkeep_add_executable(${name} SOURCES ${ARG_SOURCES}
    DEPS ${ARG_DEPS} mapkeep_test_support GTest::gtest GTest::gtest_main)
  if(NOT TARGET ${name})
    return()
  endif()
  if(NOT ARG_TIMEOUT)
    set(ARG_TIMEOUT 300)
  endif()
  math(EXPR ARG_TIMEOUT "${ARG_TIMEOUT} * ${MAPKEEP_TEST_TIMEOUT_SCALE}")
  set(labels unit ${ARG_LABELS})
  gtest_discover_tests(${name}
    DISCOVERY_MODE PRE_TEST
    PROPERTIES LABELS "${labels}" TIMEOUT ${ARG_TIMEOUT})
endfunction()

foreach(module common io sim eval storage align persistence change pipeline proto daemon place client web soak)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${module}/CMakeLists.txt)
    add_subdirectory(${module})
  endif()
endforeach()

if(MAPKEEP_FUZZ)
  add_subdirectory(fuzz)
endif()

if(MAPKEEP_BUILD_BENCH AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/bench/CMakeLists.txt)
  add_subdirectory(bench)
endif()
