# limner_storage: the tile store (SQLite catalog, OpenVDB index, candidates).
file(GLOB LIMNER_STORAGE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
add_library(limner_storage STATIC ${LIMNER_STORAGE_SOURCES})
target_link_libraries(limner_storage
  PUBLIC limner_engine
  PRIVATE SQLite::SQLite3 OpenVDB::openvdb nlohmann_json::nlohmann_json)
