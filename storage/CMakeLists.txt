# limner_storage: the out-of-core tile store. Tiles (OpenVDB point grids),
# the store's SQLite catalog, tile cache, spatial index, LOD nodes, ingest,
# normals with halo, candidate blocks and spills.
add_library(limner_storage STATIC
  candidate_spill.cc candidate_store.cc errors.cc ingest.cc lod.cc process_memory.cc
  spatial_index.cc sqlite_db.cc store_nearest.cc tile_catalog.cc tile_normals.cc
  tile_store.cc)
target_link_libraries(limner_storage
  PUBLIC limner_pipeline
  PRIVATE SQLite::SQLite3 OpenVDB::openvdb nlohmann_json::nlohmann_json)

limner_add_tests(limner_storage_tests
  SOURCES candidate_store_test.cc lod_test.cc tile_store_test.cc LIBS limner_storage)

add_subdirectory(viewer)
