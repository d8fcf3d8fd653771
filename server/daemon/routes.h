// Route registration, one function per resource (routes_*.cc).
#pragma once

#include <cstdint>
#include <string>

#include "server/daemon/metrics.h"
#include "server/daemon/router.h"
#include "service/session_store.h"

namespace limner::daemon {

struct DaemonContext {
  service::SessionStore* store = nullptr;
  Metrics* metrics = nullptr;
  uint64_t max_map_bytes = 0;    // PUT map
  uint64_t max_image_bytes = 0;  // PUT images/{filename}
  uint64_t max_text_bytes = 0;   // cameras, trajectory, extrinsic
  uint64_t max_json_bytes = 0;   // JSON request bodies
  std::string web_dir;           // the built viewer (web/dist); "" = none
};

void AddSessionRoutes(Router& router, DaemonContext& context);
void AddUploadRoutes(Router& router, DaemonContext& context);
void AddResultRoutes(Router& router, DaemonContext& context);
void AddSystemRoutes(Router& router, DaemonContext& context);
void AddTileRoutes(Router& router, DaemonContext& context);

// A query parameter, or "" when absent.
std::string Param(const httplib::Request& req, const char* name);

}  // namespace limner::daemon
