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
