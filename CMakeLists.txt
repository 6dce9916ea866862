cmake_minimum_required(VERSION 3.22)
project(mapkeep VERSION 0.1.0 DESCRIPTION "Lifelong LiDAR map server" LANGUAGES C CXX)

# Default build type only when the user chose none (never forced).
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

option(MAPKEEP_BUILD_TESTS "Build the GoogleTest suites" ON)
option(MAPKEEP_BUILD_BENCH "Build the benchmarks in tests/bench" OFF)
option(MAPKEEP_USE_LLD "Link with lld when available (GNU ld is slow here)" ON)
option(MAPKEEP_WERROR "Treat warnings in mapkeep code as errors" ON)
option(MAPKEEP_SANITIZE_ADDRESS "Build with AddressSanitizer + UBSan" OFF)
option(MAPKEEP_SANITIZE_THREAD "Build with ThreadSanitizer" OFF)
option(MAPKEEP_FUZZ "Build the libFuzzer targets in tests/fuzz (clang; instruments every library)" OFF)

list(APPEND CMAKE_MODULE_PATH ${PROJECT_SOURCE_DIR}/cmake)
include(MapkeepOptions)

# ---- dependencies (all from Debian packages) ----
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
set(CMAKE_DISABLE_FIND_PACKAGE_VTK ON)  # no VTK/Qt on any link line
find_package(PCL 1.12 REQUIRED COMPONENTS common kdtree search octree filters features registration sample_consensus)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs features2d calib3d dnn)
find_package(Threads REQUIRED)
find_package(SQLite3 REQUIRED)
find_package(spdlog REQUIRED)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(cppzmq REQUIRED)
find_package(CLI11 REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(ZSTD REQUIRED IMPORTED_TARGET libzstd)
# libpq (libpq-dev): the PostgreSQL metadata store of multi-node deployments (issue 25).
pkg_check_modules(LIBPQ REQUIRED IMPORTED_TARGET libpq)
find_package(OpenMP)

# PCL exports plain variables; wrap them once in an interface target with SYSTEM includes so
# PCL's own warnings never fail our -Werror build.
add_library(mapkeep_pcl INTERFACE)
target_include_directories(mapkeep_pcl SYSTEM INTERFACE ${PCL_INCLUDE_DIRS})
target_compile_definitions(mapkeep_pcl INTERFACE ${PCL_DEFINITIONS})
target_link_libraries(mapkeep_pcl INTERFACE ${PCL_LIBRARIES} Eigen3::Eigen)

add_library(mapkeep_opencv INTERFACE)
target_include_directories(mapkeep_opencv SYSTEM INTERFACE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(mapkeep_opencv INTERFACE ${OpenCV_LIBS})

# ---- the parts; links point downwards only: client -> proto -> core, daemon -> storage ----
add_subdirectory(core)
add_subdirectory(storage)
add_subdirectory(proto)
add_subdirectory(daemon)
add_subdirectory(client)

if(MAPKEEP_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
