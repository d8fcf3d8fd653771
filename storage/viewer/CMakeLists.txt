# limner_viewer: what viewers read from a store. Node / hierarchy / Potree
# codecs and the node service behind the tile routes.
add_library(limner_viewer STATIC tile_server.cc)
target_link_libraries(limner_viewer
  PUBLIC limner_storage
  PRIVATE SQLite::SQLite3 OpenVDB::openvdb nlohmann_json::nlohmann_json)

limner_add_tests(limner_viewer_tests
  SOURCES tile_server_chunks_test.cc tile_server_test.cc LIBS limner_viewer)
