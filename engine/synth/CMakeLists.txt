# limner_synth: the synthetic rig (`limner synth`), synthetic align scenes
# and the align driver of the benchmarks, and evaluation (`limner eval`).
add_library(limner_synth STATIC
  align_driver.cc camera_render.cc eval.cc glyphs.cc ground_truth.cc lidar_sim.cc rig_path.cc
  street_layout.cc synth.cc synth_scene.cc synth_texture.cc synthetic_scene.cc)
target_link_libraries(limner_synth
  PUBLIC limner_pipeline
  PRIVATE ${OpenCV_LIBS} nlohmann_json::nlohmann_json)
target_include_directories(limner_synth SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})

limner_add_tests(limner_synth_tests SOURCES synth_test.cc LIBS limner_synth)
