# limner_storage: the session store (SQLite catalog and job queue, session
# directories); the tile store (OpenVDB index) arrives with the out-of-core issue.
file(GLOB LIMNER_STORAGE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
add_library(limner_storage STATIC ${LIMNER_STORAGE_SOURCES})
target_link_libraries(limner_storage
  PUBLIC limner_engine
  PRIVATE SQLite::SQLite3 OpenVDB::openvdb nlohmann_json::nlohmann_json)
