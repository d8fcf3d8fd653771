# Benchmarks (tests/bench); unit tests sit beside their sources, one binary
# per library (limner_add_tests in the top-level CMakeLists.txt).
find_package(benchmark REQUIRED)
add_executable(align_benchmark bench/align_benchmark.cc)
target_link_libraries(align_benchmark PRIVATE limner_synth benchmark::benchmark)
foreach(name colorize_image_benchmark ingest_benchmark)
  add_executable(${name} bench/${name}.cc)
  target_link_libraries(${name} PRIVATE limner_service limner_synth benchmark::benchmark)
endforeach()
