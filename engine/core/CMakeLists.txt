# limner_core: rigid transforms, camera models, check macros, ParallelFor,
# clock and small statistics. Eigen only; every other library builds on it.
add_library(limner_core STATIC camera.cc check.cc rigid3.cc)
target_include_directories(limner_core PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(limner_core PUBLIC Eigen3::Eigen Threads::Threads)

limner_add_tests(limner_core_tests SOURCES lru_cache_test.cc rigid3_test.cc LIBS limner_core)
