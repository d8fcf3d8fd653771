# limner_cli: the `limner` commands (offline ones over the service layer and
# the HTTP client ones), flags and progress only.
add_library(limner_cli STATIC
  cli/api_client.cc cli/cmd_client.cc cli/cmd_colorize.cc cli/cmd_eval.cc cli/cmd_ingest.cc
  cli/cmd_synth.cc)
target_link_libraries(limner_cli
  PUBLIC limner_service limner_synth
  PRIVATE CLI11::CLI11 nlohmann_json::nlohmann_json PkgConfig::HTTPLIB)

# limner_daemon: routes, auth, metrics and upload streaming of limnerd.
# Only these files include httplib.h (slow to compile).
add_library(limner_daemon STATIC
  daemon/auth.cc daemon/byte_ranges.cc daemon/compressed.cc daemon/metrics.cc daemon/router.cc
  daemon/routes_results.cc daemon/routes_sessions.cc daemon/routes_system.cc
  daemon/routes_tiles.cc daemon/routes_uploads.cc daemon/task_queue.cc daemon/upload.cc)
target_link_libraries(limner_daemon
  PUBLIC limner_service PkgConfig::HTTPLIB
  PRIVATE nlohmann_json::nlohmann_json ${OpenCV_LIBS})
# The image crop route (routes_tiles.cc) draws with OpenCV.
target_include_directories(limner_daemon SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})

limner_add_tests(limner_daemon_tests
  SOURCES daemon/byte_ranges_test.cc daemon/router_test.cc daemon/upload_test.cc
  LIBS limner_daemon)

add_executable(limner cli/main.cc)
target_link_libraries(limner PRIVATE limner_cli CLI11::CLI11)
add_executable(limnerd daemon/main.cc)
target_link_libraries(limnerd PRIVATE limner_daemon CLI11::CLI11)
