# limner_color: one image's scene -> visibility -> colorizer, then scoring,
# exposure compensation and the merge across images; surface normals.
add_library(limner_color STATIC
  exposure.cc image_colorizer.cc merge.cc scene.cc scoring.cc surface_geometry.cc visibility.cc)
target_link_libraries(limner_color PUBLIC limner_core PRIVATE ${PCL_LIBRARIES})
target_include_directories(limner_color SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
# errno from sqrt/exp is never read here; without this flag every sqrtf is
# a possible libm call and the per-point loops cannot vectorize.
set_source_files_properties(image_colorizer.cc PROPERTIES COMPILE_OPTIONS "-fno-math-errno")

limner_add_tests(limner_color_tests
  SOURCES image_colorizer_test.cc project_scene_test.cc scoring_merge_test.cc visibility_test.cc
  LIBS limner_color)
