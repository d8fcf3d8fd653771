# limner_server: the CLI commands (offline ones and the HTTP client ones),
# thin layers over storage.
file(GLOB LIMNER_SERVER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cli/*.cc)
list(FILTER LIMNER_SERVER_SOURCES EXCLUDE REGEX ".*/main\\.cc$")
add_library(limner_server STATIC ${LIMNER_SERVER_SOURCES})
target_link_libraries(limner_server
  PUBLIC limner_storage
  PRIVATE CLI11::CLI11 nlohmann_json::nlohmann_json PkgConfig::HTTPLIB)

# limner_daemon: routes, auth, metrics and upload streaming of limnerd.
# Only these files include httplib.h (slow to compile).
file(GLOB LIMNER_DAEMON_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/daemon/*.cc)
list(FILTER LIMNER_DAEMON_SOURCES EXCLUDE REGEX ".*/main\\.cc$")
add_library(limner_daemon STATIC ${LIMNER_DAEMON_SOURCES})
target_link_libraries(limner_daemon
  PUBLIC limner_storage PkgConfig::HTTPLIB
  PRIVATE nlohmann_json::nlohmann_json ${OpenCV_LIBS})
# The image crop route (routes_tiles.cc) draws with OpenCV.
target_include_directories(limner_daemon SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})

add_executable(limner cli/main.cc)
target_link_libraries(limner PRIVATE limner_server CLI11::CLI11)
add_executable(limnerd daemon/main.cc)
target_link_libraries(limnerd PRIVATE limner_daemon CLI11::CLI11)
