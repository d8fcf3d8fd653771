// Liveness, metrics and the placeholder start page (the viewer replaces it).
#include <sstream>

#include "server/daemon/routes.h"

namespace limner::daemon {
namespace {

std::string Html(const std::string& s) {
  std::string out;
  for (char c : s) {
    switch (c) {
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '&':
        out += "&amp;";
        break;
      case '"':
        out += "&quot;";
        break;
      default:
        out += c;
    }
  }
  return out;
}

}  // namespace

void AddSystemRoutes(Router& router, DaemonContext& ctx) {
  auto healthz = [](const httplib::Request&, httplib::Response& res,
                    const httplib::ContentReader*) { SendJson(res, 200, R"({"status":"ok"})"); };
  auto metrics = [&ctx](const httplib::Request&, httplib::Response& res,
                        const httplib::ContentReader*) {
    const storage::JobCounts c = ctx.store->AllJobCounts();
    std::vector<std::pair<std::string, double>> gauges = {
        {"limnerd_jobs{state=\"queued\"}", double(c.queued)},
        {"limnerd_jobs{state=\"running\"}", double(c.running)},
        {"limnerd_jobs{state=\"done\"}", double(c.done)},
        {"limnerd_jobs{state=\"failed\"}", double(c.failed)},
        {"limnerd_points_colored", double(ctx.store->PointsColored())},
        {"limnerd_sessions", double(ctx.store->SessionNames().size())}};
    res.status = 200;
    res.set_content(ctx.metrics->Render(gauges), "text/plain; version=0.0.4");
  };
  router.Add("GET", "/healthz", healthz);
  router.Add("GET", "/api/v1/healthz", healthz);
  router.Add("GET", "/metrics", metrics);
  router.Add("GET", "/api/v1/metrics", metrics);
  router.Add(
      "GET", "/",
      [&ctx](const httplib::Request& req, httplib::Response& res, const httplib::ContentReader*) {
        std::ostringstream page;
        page << "<!doctype html><html><head><meta charset=\"utf-8\"><title>Limner</title>"
                "</head><body><h1>Limner</h1><p>The web viewer is not in this build yet. "
                "Sessions:</p><ul>";
        const std::string selected = Param(req, "session");
        for (const auto& [id, name] : ctx.store->SessionNames()) {
          page << "<li" << (id == selected ? " style=\"font-weight:bold\"" : "")
               << "><a href=\"/api/v1/sessions/" << Html(id) << "\">" << Html(name) << "</a> ("
               << Html(id) << ") &middot; <a href=\"/api/v1/sessions/" << Html(id)
               << "/export?format=ply\">export</a></li>";
        }
        page << "</ul></body></html>\n";
        res.status = 200;
        res.set_content(page.str(), "text/html; charset=utf-8");
      });
}

}  // namespace limner::daemon
