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

option(LIMNER_BUILD_TESTS "Build unit tests and benchmarks" ON)
if(LIMNER_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  include(GoogleTest)
endif()

# limner_add_tests(NAME SOURCES a_test.cc ... LIBS lib ...): the unit tests
# of one library, beside its sources, in a binary that links that library
# (plus, where a test needs generated data, the synthetic rig) and the
# header-only helpers in tests/support.
function(limner_add_tests name)
  if(NOT LIMNER_BUILD_TESTS)
    return()
  endif()
  cmake_parse_arguments(T "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${T_SOURCES})
  target_link_libraries(${name} PRIVATE ${T_LIBS} ${OpenCV_LIBS} GTest::gtest_main)
  target_include_directories(${name} SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
  target_compile_definitions(${name} PRIVATE
    LIMNER_TEST_DATA_DIR="${PROJECT_SOURCE_DIR}/tests/data" LIMNER_TEST_HAVE_CALIB3D=1)
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60)
endfunction()

# Layering, enforced by the link graph (each arrow: "links, may include"):
#   server/{cli,daemon} -> service -> storage/viewer -> storage
#     -> engine/pipeline -> engine/align -> engine/color -> engine/core
#   engine/pipeline -> engine/io -> engine/core;  engine/synth -> engine/pipeline
add_subdirectory(engine/core)
add_subdirectory(engine/io)
add_subdirectory(engine/color)
add_subdirectory(engine/align)
add_subdirectory(engine/pipeline)
add_subdirectory(engine/synth)
add_subdirectory(storage)
add_subdirectory(service)
add_subdirectory(server)
if(LIMNER_BUILD_TESTS)
  add_subdirectory(tests)
endif()
