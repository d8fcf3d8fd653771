cmake_minimum_required(VERSION 3.18)
# C is enabled because PCL's config pulls in VTK, whose MPI target needs it.
project(limner VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
# Off by default: PCL and Ceres are built for baseline x86-64, and Eigen's
# alignment differs under AVX, so mixing them is unsafe (see README).
option(LIMNER_NATIVE "Optimize for the build machine's CPU (-march=native)" OFF)
set(CMAKE_CXX_FLAGS_RELEASE "-O3 -DNDEBUG")
if(LIMNER_NATIVE)
  string(APPEND CMAKE_CXX_FLAGS_RELEASE " -march=native")
endif()
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM)
  set(CMAKE_CXX_COMPILER_LAUNCHER ${CCACHE_PROGRAM})
endif()

find_package(Eigen3 REQUIRED NO_MODULE)
find_package(yaml-cpp REQUIRED)
find_package(nlohmann_json REQUIRED)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs calib3d)
find_package(PCL REQUIRED COMPONENTS common io kdtree search features)
find_package(Ceres REQUIRED)
find_package(SQLite3 REQUIRED)
find_package(Threads REQUIRED)
find_package(CLI11 REQUIRED)
list(APPEND CMAKE_MODULE_PATH /usr/lib/x86_64-linux-gnu/cmake/OpenVDB)
find_package(OpenVDB REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)

add_compile_options(-Wall -Wextra -Wno-unused-parameter)

# Layering, enforced by the link graph:
#   limner_server -> limner_storage -> limner_engine -> limner_core
add_subdirectory(engine/core)
add_subdirectory(engine)
add_subdirectory(storage)
add_subdirectory(server)

option(LIMNER_BUILD_TESTS "Build unit tests and benchmarks" ON)
if(LIMNER_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
