# limner_engine: scene extraction, visibility, coloring, scoring, merging,
# alignment, the synthetic rig and evaluation. Knows nothing of HTTP or SQL.
file(GLOB LIMNER_ENGINE_SOURCES CONFIGURE_DEPENDS
  ${CMAKE_CURRENT_SOURCE_DIR}/*.cc ${CMAKE_CURRENT_SOURCE_DIR}/synth/*.cc
  ${CMAKE_CURRENT_SOURCE_DIR}/align/*.cc)
add_library(limner_engine STATIC ${LIMNER_ENGINE_SOURCES})
target_link_libraries(limner_engine
  PUBLIC limner_core Threads::Threads
  PRIVATE ${OpenCV_LIBS} ${PCL_LIBRARIES} Ceres::ceres nlohmann_json::nlohmann_json yaml-cpp)
target_include_directories(limner_engine SYSTEM PRIVATE ${PCL_INCLUDE_DIRS} ${OpenCV_INCLUDE_DIRS})
# errno from sqrt/exp is never read here; without this flag every sqrtf is
# a possible libm call and the per-point loops cannot vectorize.
set_source_files_properties(${CMAKE_CURRENT_SOURCE_DIR}/image_colorizer.cc
  PROPERTIES COMPILE_OPTIONS "-fno-math-errno")
