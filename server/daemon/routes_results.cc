// Results of a session's last run: the report, the export, provenance and
// nearest-point lookups.
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>

#include "server/daemon/api_error.h"
#include "server/daemon/byte_ranges.h"
#include "server/daemon/routes.h"

namespace limner::daemon {
namespace {

double FiniteParam(const httplib::Request& req, const char* name) {
  const std::string text = Param(req, name);
  if (text.empty())
    throw ApiError(400, "bad_param", std::string("query parameter '") + name + "' is required");
  char* end = nullptr;
  errno = 0;
  const double v = std::strtod(text.c_str(), &end);
  if (end != text.c_str() + text.size() || errno == ERANGE || !std::isfinite(v))
    throw ApiError(
        400, "bad_param",
        std::string("query parameter '") + name + "' must be a finite number, got '" + text + "'");
  return v;
}

}  // namespace

void AddResultRoutes(Router& router, DaemonContext& ctx) {
  router.Add(
      "GET", "/api/v1/sessions/{sid}/images",
      [&ctx](const httplib::Request& req, httplib::Response& res, const httplib::ContentReader*) {
        SendJson(res, 200, ctx.store->ImagesJson(req.matches[1]));
      });
  router.Add(
      "GET", "/api/v1/sessions/{sid}/export",
      [&ctx](const httplib::Request& req, httplib::Response& res, const httplib::ContentReader*) {
        std::string format = Param(req, "format");
        if (format.empty()) format = "ply";
        if (format != "ply" && format != "pcd" && format != "las")
          throw ApiError(400, "bad_format", "query parameter 'format' must be ply, pcd or las");
        const std::string path = ctx.store->ExportPath(req.matches[1], format);
        auto file = std::make_shared<std::ifstream>(path, std::ios::binary);
        if (!*file) throw std::runtime_error(path + ": cannot open export");
        const size_t size = std::filesystem::file_size(path);
        res.set_header("Content-Disposition",
                       "attachment; filename=\"" + req.matches[1].str() + "." + format + "\"");
        // The provider runs after this handler returned: it owns the stream.
        SendRanged(req, res, size, "application/octet-stream",
                   [file](size_t offset, size_t length, httplib::DataSink& sink) {
                     if (!sink.is_writable()) return false;
                     char buffer[1 << 16];
                     file->clear();
                     file->seekg(static_cast<std::streamoff>(offset));
                     const size_t n = std::min(length, sizeof(buffer));
                     file->read(buffer, static_cast<std::streamsize>(n));
                     const size_t got = static_cast<size_t>(file->gcount());
                     if (got == 0) return false;
                     return sink.write(buffer, got);
                   });
      });
  router.Add(
      "GET", "/api/v1/sessions/{sid}/points/{source_index}/provenance",
      [&ctx](const httplib::Request& req, httplib::Response& res, const httplib::ContentReader*) {
        const std::string text = req.matches[2];
        if (text.empty() || text.size() > 19 ||
            text.find_first_not_of("0123456789") != std::string::npos)
          throw ApiError(400, "bad_param",
                         "source_index '" + text + "' must be a non-negative integer");
        SendJson(res, 200, ctx.store->ProvenanceJson(req.matches[1], std::stoull(text)));
      });
  router.Add(
      "GET", "/api/v1/sessions/{sid}/points/nearest",
      [&ctx](const httplib::Request& req, httplib::Response& res, const httplib::ContentReader*) {
        const double x = FiniteParam(req, "x"), y = FiniteParam(req, "y"),
                     z = FiniteParam(req, "z");
        SendJson(res, 200, ctx.store->NearestJson(req.matches[1], x, y, z));
      });
}

}  // namespace limner::daemon
