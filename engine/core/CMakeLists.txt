# limner_core: geometry, camera models and file formats. No OpenCV/Ceres here;
# PCL only for its PCD reader (kept inside pcd_io.cc).
file(GLOB LIMNER_CORE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
add_library(limner_core STATIC ${LIMNER_CORE_SOURCES})
target_include_directories(limner_core PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(limner_core
  PUBLIC Eigen3::Eigen
  PRIVATE yaml-cpp nlohmann_json::nlohmann_json ${PCL_IO_LIBRARIES} ${PCL_COMMON_LIBRARIES})
target_include_directories(limner_core SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
