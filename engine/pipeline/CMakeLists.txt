# limner_pipeline: the in-memory reference pipeline (ColorizeBundle), its
# stages callable one at a time, the joint stage and report.json.
add_library(limner_pipeline STATIC image_file.cc joint_stage.cc pipeline.cc report.cc)
target_link_libraries(limner_pipeline
  PUBLIC limner_align limner_io
  PRIVATE ${OpenCV_LIBS} nlohmann_json::nlohmann_json)
target_include_directories(limner_pipeline SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})

# The joint-stage test colors a small synthetic bundle (limner_synth).
limner_add_tests(limner_pipeline_tests
  SOURCES joint_stage_test.cc report_test.cc LIBS limner_pipeline limner_synth)
