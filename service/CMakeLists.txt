# limner_service: the one coloring run over a store that `limner colorize`
# and the daemon's jobs both drive; the daemon's sessions, catalog and queue.
add_library(limner_service STATIC
  catalog.cc coloring_run.cc job_queue.cc session_store.cc store_colorizer.cc)
target_link_libraries(limner_service
  PUBLIC limner_viewer
  PRIVATE SQLite::SQLite3 OpenVDB::openvdb nlohmann_json::nlohmann_json)

# The service tests color small synthetic bundles (limner_synth).
limner_add_tests(limner_service_tests
  SOURCES catalog_test.cc job_queue_test.cc store_colorizer_test.cc
  LIBS limner_service limner_synth)
