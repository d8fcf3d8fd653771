# limner_server: the CLI commands and the daemon, thin layers over storage.
file(GLOB LIMNER_SERVER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cli/*.cc)
list(FILTER LIMNER_SERVER_SOURCES EXCLUDE REGEX ".*/main\\.cc$")
add_library(limner_server STATIC ${LIMNER_SERVER_SOURCES})
target_link_libraries(limner_server
  PUBLIC limner_storage
  PRIVATE CLI11::CLI11 nlohmann_json::nlohmann_json)

add_executable(limner cli/main.cc)
target_link_libraries(limner PRIVATE limner_server CLI11::CLI11)
add_executable(limnerd daemon/main.cc)
target_link_libraries(limnerd PRIVATE limner_server PkgConfig::HTTPLIB)
