find_package(GTest REQUIRED)
find_package(benchmark REQUIRED)

file(GLOB LIMNER_UNIT_TESTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/unit/*.cc)
add_executable(limner_unit_tests ${LIMNER_UNIT_TESTS})
target_link_libraries(limner_unit_tests PRIVATE limner_server ${OpenCV_LIBS} GTest::gtest_main)
target_include_directories(limner_unit_tests SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_compile_definitions(limner_unit_tests PRIVATE
  LIMNER_TEST_DATA_DIR="${CMAKE_CURRENT_SOURCE_DIR}/data" LIMNER_TEST_HAVE_CALIB3D=1)
include(GoogleTest)
gtest_discover_tests(limner_unit_tests DISCOVERY_TIMEOUT 60)

file(GLOB LIMNER_BENCHMARKS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bench/*_benchmark.cc)
foreach(src ${LIMNER_BENCHMARKS})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE limner_server benchmark::benchmark)
endforeach()
