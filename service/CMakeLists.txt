# limner_service: the one coloring run over a store that `limner colorize`
# and the daemon's jobs both drive; the daemon's sessions, catalog and queue.
add_library(limner_service STATIC
  catalog.cc coloring_session.cc job_queue.cc joint_stage_store.cc session_store.cc)
target_link_libraries(limner_service
  PUBLIC limner_viewer
  PRIVATE SQLite::SQLite3 OpenVDB::openvdb nlohmann_json::nlohmann_json)

# The service tests color small synthetic bundles (limner_synth).
limner_add_tests(limner_service_tests
  SOURCES coloring_session_test.cc LIBS limner_service limner_synth)
