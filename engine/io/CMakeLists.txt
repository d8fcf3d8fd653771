# limner_io: the file formats. PLY / PCD / LAS readers and writers, poses and
# trajectories, camera YAML, session bundles, atomic file replacement.
# PCL only for its PCD reader (kept inside pcd_io.cc).
add_library(limner_io STATIC
  atomic_file.cc bundle.cc camera_yaml.cc las_io.cc las_writer.cc pcd_io.cc ply_io.cc
  point_reader.cc pose_io.cc)
target_link_libraries(limner_io
  PUBLIC limner_core
  PRIVATE yaml-cpp nlohmann_json::nlohmann_json ${PCL_IO_LIBRARIES} ${PCL_COMMON_LIBRARIES})
target_include_directories(limner_io SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})

limner_add_tests(limner_io_tests
  SOURCES atomic_file_test.cc bundle_test.cc camera_test.cc camera_yaml_test.cc las_io_test.cc las_writer_test.cc
          pcd_io_test.cc ply_io_test.cc pose_io_test.cc
  LIBS limner_io)
