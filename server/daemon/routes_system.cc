// Liveness, metrics and the web viewer (web/, built into --web-dir): "/"
// answers its index.html, "/assets/..." its bundle. Without a built viewer
// "/" is a plain page listing the sessions and saying how to build it.
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <memory>
#include <mutex>
#include <sstream>

#include "server/daemon/api_error.h"
#include "server/daemon/compressed.h"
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

// The viewer's files, compressed once per version of the file.
class AssetCache {
 public:
  // nullptr when the file does not exist.
  std::shared_ptr<const Payload> Get(const std::string& path) {
    std::error_code ec;
    const auto mtime = std::filesystem::last_write_time(path, ec);
    if (ec) return nullptr;
    const std::string key = path + "@" + std::to_string(mtime.time_since_epoch().count());
    {
      std::lock_guard<std::mutex> lock(mutex_);
      const auto it = entries_.find(key);
      if (it != entries_.end()) return it->second;
    }
    auto payload = MakePayload(ReadFile(path));
    std::lock_guard<std::mutex> lock(mutex_);
    if (entries_.size() > 64) entries_.clear();  // a rebuilt bundle: old versions go
    entries_[key] = payload;
    return payload;
  }

 private:
  static std::string ReadFile(const std::string& path) {
    std::ifstream in(path, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  }
  std::mutex mutex_;
  std::map<std::string, std::shared_ptr<const Payload>> entries_;
};

std::string ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return "";
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

const char* ContentType(const std::string& path) {
  const std::string ext = std::filesystem::path(path).extension().string();
  if (ext == ".js" || ext == ".mjs") return "application/javascript";
  if (ext == ".css") return "text/css";
  if (ext == ".html") return "text/html; charset=utf-8";
  if (ext == ".json" || ext == ".map") return "application/json";
  if (ext == ".png") return "image/png";
  if (ext == ".svg") return "image/svg+xml";
  if (ext == ".wasm") return "application/wasm";
  return "application/octet-stream";
}

std::string PlaceholderPage(DaemonContext& ctx, const std::string& selected) {
  std::ostringstream page;
  page << "<!doctype html><html><head><meta charset=\"utf-8\"><title>Limner</title>"
          "</head><body><h1>Limner</h1><p>The web viewer is not built: run "
          "<code>(cd web &amp;&amp; npm ci &amp;&amp; npm run build)</code> or "
          "<code>tests/run.sh</code>, or start limnerd with <code>--web-dir DIR</code>. "
          "Sessions:</p><ul>";
  for (const auto& [id, name] : ctx.store->SessionNames()) {
    page << "<li" << (id == selected ? " style=\"font-weight:bold\"" : "")
         << "><a href=\"/api/v1/sessions/" << Html(id) << "\">" << Html(name) << "</a> ("
         << Html(id) << ") &middot; <a href=\"/api/v1/sessions/" << Html(id)
         << "/export?format=ply\">export</a></li>";
  }
  page << "</ul></body></html>\n";
  return page.str();
}

}  // namespace

void AddSystemRoutes(Router& router, DaemonContext& ctx) {
  auto healthz = [](const httplib::Request&, httplib::Response& res,
                    const httplib::ContentReader*) { SendJson(res, 200, R"({"status":"ok"})"); };
  auto metrics = [&ctx](const httplib::Request&, httplib::Response& res,
                        const httplib::ContentReader*) {
    const service::JobCounts c = ctx.store->AllJobCounts();
    std::vector<std::pair<std::string, double>> gauges = {
        {"limnerd_jobs{state=\"queued\"}", double(c.queued)},
        {"limnerd_jobs{state=\"running\"}", double(c.running)},
        {"limnerd_jobs{state=\"done\"}", double(c.done)},
        {"limnerd_jobs{state=\"failed\"}", double(c.failed)},
        {"limnerd_points_colored", double(ctx.store->PointsColored())},
        {"limnerd_sessions", double(ctx.store->SessionNames().size())}};
    const service::SessionStore::CacheTotals cache = ctx.store->TileCacheTotals();
    gauges.push_back({"limnerd_tile_cache_hits", double(cache.hits)});
    gauges.push_back({"limnerd_tile_cache_misses", double(cache.misses)});
    gauges.push_back({"limnerd_tile_cache_evictions", double(cache.evictions)});
    gauges.push_back({"limnerd_tile_cache_bytes", double(cache.bytes)});
    gauges.push_back({"limnerd_tile_cache_capacity_bytes", double(cache.capacity_bytes)});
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
        const std::string selected = Param(req, "session");
        std::string page = ctx.web_dir.empty() ? "" : ReadFile(ctx.web_dir + "/index.html");
        res.status = 200;
        if (page.empty()) {
          res.set_content(PlaceholderPage(ctx, selected), "text/html; charset=utf-8");
          return;
        }
        // The session named in the URL, for scripts that read the page
        // without running it (the viewer itself reads location.search).
        const size_t head = page.find("</head>");
        if (!selected.empty() && head != std::string::npos)
          page.insert(head, "<meta name=\"limner-session\" content=\"" + Html(selected) + "\">");
        res.set_header("Cache-Control", "no-cache");
        res.set_content(page, "text/html; charset=utf-8");
      });
  auto assets = std::make_shared<AssetCache>();
  router.Add("GET", "/assets/{filename}",
             [&ctx, assets](const httplib::Request& req, httplib::Response& res,
                            const httplib::ContentReader*) {
               const std::string name = req.matches[1];
               // Bundler output only: plain names, no way out of the directory.
               if (ctx.web_dir.empty() || !service::SessionStore::ValidFileName(name))
                 throw ApiError(404, "not_found", "no asset '" + name + "'");
               const auto payload = assets->Get(ctx.web_dir + "/assets/" + name);
               if (!payload) throw ApiError(404, "not_found", "no asset '" + name + "'");
               res.set_header("Cache-Control", "no-cache");
               SendPayload(req, res, payload, ContentType(name));
             });
}

}  // namespace limner::daemon
