// PUT map, cameras, trajectory, extrinsic and images: stream the body to a
// file in the session's uploads/, validate it with the engine's readers,
// rename it into place.
#include <cstdio>

#include "server/daemon/api_error.h"
#include "server/daemon/routes.h"
#include "server/daemon/upload.h"
#include "service/session_store.h"

namespace limner::daemon {
namespace {

// Removes the upload file on every path out, including the error paths
// Install* do not cover (body errors, a session deleted meanwhile).
struct UploadFile {
  std::string path;
  ~UploadFile() { std::remove(path.c_str()); }
};

void CheckName(const std::string& what, const std::string& name) {
  if (!service::SessionStore::ValidFileName(name))
    throw ApiError(400, "bad_name",
                   what + " '" + name +
                       "' must be a plain file name (letters, digits, '.', '_', '-'; no path "
                       "separators, no leading dot)");
}

}  // namespace

void AddUploadRoutes(Router& router, DaemonContext& ctx) {
  router.Add("PUT", "/api/v1/sessions/{sid}/map",
             [&ctx](const httplib::Request& req, httplib::Response& res,
                    const httplib::ContentReader* reader) {
               const std::string format = Param(req, "format");
               if (format != "ply" && format != "pcd" && format != "las")
                 throw ApiError(
                     400, "bad_format",
                     "query parameter 'format' must be ply, pcd or las" +
                         (format.empty() ? std::string(" (missing)") : " (got '" + format + "')"));
               UploadFile upload{ctx.store->NewUploadPath(req.matches[1])};
               ReceiveToFile(req, *reader, upload.path, ctx.max_map_bytes);
               SendJson(res, 200, ctx.store->InstallMap(req.matches[1], upload.path, format));
             });
  router.Add("PUT", "/api/v1/sessions/{sid}/cameras/{name}",
             [&ctx](const httplib::Request& req, httplib::Response& res,
                    const httplib::ContentReader* reader) {
               const std::string name = req.matches[2];
               CheckName("camera name", name);
               UploadFile upload{ctx.store->NewUploadPath(req.matches[1])};
               ReceiveToFile(req, *reader, upload.path, ctx.max_text_bytes);
               SendJson(res, 200, ctx.store->InstallCamera(req.matches[1], name, upload.path));
             });
  // The trajectory and the extrinsic guess: small text files, validated and
  // installed by the store.
  using Install = std::string (service::SessionStore::*)(const std::string&, const std::string&);
  for (const auto& [path, install] :
       {std::pair<const char*, Install>{"/api/v1/sessions/{sid}/trajectory",
                                        &service::SessionStore::InstallTrajectory},
        std::pair<const char*, Install>{"/api/v1/sessions/{sid}/extrinsic",
                                        &service::SessionStore::InstallExtrinsic}}) {
    router.Add("PUT", path,
               [&ctx, install = install](const httplib::Request& req, httplib::Response& res,
                                         const httplib::ContentReader* reader) {
                 UploadFile upload{ctx.store->NewUploadPath(req.matches[1])};
                 ReceiveToFile(req, *reader, upload.path, ctx.max_text_bytes);
                 SendJson(res, 200, ((*ctx.store).*install)(req.matches[1], upload.path));
               });
  }
  router.Add("PUT", "/api/v1/sessions/{sid}/images/{filename}",
             [&ctx](const httplib::Request& req, httplib::Response& res,
                    const httplib::ContentReader* reader) {
               const std::string filename = req.matches[2];
               CheckName("image file name", filename);
               UploadFile upload{ctx.store->NewUploadPath(req.matches[1])};
               ReceiveToFile(req, *reader, upload.path, ctx.max_image_bytes);
               SendJson(res, 200,
                        ctx.store->InstallImage(req.matches[1], filename, upload.path,
                                                Param(req, "camera"), Param(req, "timestamp"),
                                                Param(req, "pose")));
             });
}

}  // namespace limner::daemon
