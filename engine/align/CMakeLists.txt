# limner_align: the per-image target-free estimator (depth and intensity
# edges, NID, the road fallback) and the joint photometric solver.
add_library(limner_align STATIC
  alignment.cc image_edges.cc joint_photometric.cc lidar_edges.cc nid.cc
  road_markings.cc road_structure.cc vertical_structure.cc)
target_link_libraries(limner_align PUBLIC limner_color PRIVATE ${OpenCV_LIBS} Ceres::ceres)
target_include_directories(limner_align SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})

# The synthetic align scenes come from the synthetic rig (limner_synth).
limner_add_tests(limner_align_tests
  SOURCES alignment_test.cc hard_cases_test.cc project_block_test.cc road_markings_test.cc road_structure_test.cc
          vertical_structure_test.cc
  LIBS limner_align limner_synth)
