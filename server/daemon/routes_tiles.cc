// Tiles for viewers: the LOD hierarchy and binary nodes of a session's tile
// store (storage/tile_server.h has the node format), and crops of source
// images around one pixel for the provenance panel.
// clang-format off
// Eigen (via the storage headers) before httplib: httplib pulls in
// <resolv.h>, whose `_res` macro breaks Eigen's product kernels.
#include "storage/viewer/tile_server.h"
#include "engine/pipeline/image_file.h"
#include "storage/lod.h"
#include "storage/tile_store.h"
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
// clang-format on

#include <httplib.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <mutex>

#include "engine/core/lru_cache.h"
#include "server/daemon/api_error.h"
#include "server/daemon/byte_ranges.h"
#include "server/daemon/compressed.h"
#include "server/daemon/routes.h"

namespace limner::daemon {
namespace {

// One TileServer per session, reopened when the store is re-ingested (its
// identity changes) and dropped past a few sessions (each maps a file).
// A request for a session already open costs one stat (the identity): the
// catalog (SQLite, behind the store's mutex) is asked only on a change, and
// a deleted session's store is gone, so it falls through to the catalog's
// 404.
class TileServers {
 public:
  std::shared_ptr<storage::TileServer> Get(service::SessionStore& sessions,
                                           const std::string& sid) {
    if (auto open = servers_.Find(sid))
      if (open->server && storage::TileServer::StoreIdentity(open->dir) == open->server->identity())
        return open->server;
    const std::string dir = sessions.TileStoreDir(sid);  // NotFound for unknown sessions
    const storage::StoreStatus status = storage::InspectStore(dir);
    if (!status.complete) throw ApiError(404, "no_tile_store", "session has no tile store yet");
    const std::string identity = storage::TileServer::StoreIdentity(dir);
    if (identity.empty())
      throw ApiError(404, "no_lod", "the session's tile store has no LOD hierarchy");
    storage::TileServerOptions options;
    options.compress = Gzip;
    auto slot = std::make_shared<Slot>();
    slot->dir = dir;
    slot->server = std::make_shared<storage::TileServer>(dir, options);
    // Two requests may open the same session at once: one server is kept.
    return servers_.Put(sid, slot, Budget(options))->server;
  }

 private:
  // A server's own caches bound what it holds.
  static size_t Budget(const storage::TileServerOptions& o) {
    return o.node_cache_bytes + o.tile_cache_bytes;
  }
  struct Slot {
    std::string dir;
    std::shared_ptr<storage::TileServer> server;
  };
  static constexpr size_t kMaxSessions = 4;  // each holds up to ~190 MiB of caches
  LruCache<std::string, Slot> servers_{kMaxSessions * Budget(storage::TileServerOptions())};
};

// Compressed hierarchies by ETag: viewers poll it while a session processes.
class PayloadCache {
 public:
  explicit PayloadCache(size_t capacity_bytes) : payloads_(capacity_bytes) {}
  std::shared_ptr<const Payload> Get(const std::string& etag, const std::string& body) {
    // Compressed outside the cache's lock: gzip of a large JSON.
    return payloads_.GetOrLoad(etag, [&](size_t* bytes) {
      auto payload = MakePayload(body);
      *bytes = payload->body.size() + payload->gzip.size();
      return payload;
    });
  }

 private:
  LruCache<std::string, Payload> payloads_;
};

// One spelling per node (ParseNodeKey): another would be answered, and its
// node file written, once per spelling.
void CheckNodeKey(const std::string& key) {
  if (!storage::ParseNodeKey(key))
    throw ApiError(400, "bad_param",
                   "node key '" + key.substr(0, 80) +
                       "' must be D-X-Y-Z: four decimal integers without leading zeros");
}

bool MatchesEtag(const httplib::Request& req, const std::string& etag) {
  const std::string inm = req.get_header_value("If-None-Match");
  return !inm.empty() && (inm == "*" || inm.find(etag) != std::string::npos);
}

// Content that changes without a URL change (hierarchies while a session
// processes): tagged, revalidated every time, 304 when the client has it.
bool NotModified(const httplib::Request& req, httplib::Response& res, const std::string& etag) {
  res.set_header("ETag", etag);
  res.set_header("Cache-Control", "no-cache");
  if (!MatchesEtag(req, etag)) return false;
  res.status = 304;
  return true;
}

MergeMode ModeParam(const httplib::Request& req) {
  const std::string text = Param(req, "mode");
  if (text.empty()) return MergeMode::kReliability;
  try {
    return ParseMergeMode(text);
  } catch (const std::exception&) {
    throw ApiError(400, "bad_param", "query parameter 'mode' must be reliability, first or mean");
  }
}

bool AcceptsGzip(const httplib::Request& req) {
  return req.get_header_value("Accept-Encoding").find("gzip") != std::string::npos;
}

// Serves a shared buffer without copying it.
void SendShared(const httplib::Request& req, httplib::Response& res,
                std::shared_ptr<const storage::EncodedNode> node, bool gzip) {
  SendRanged(req, res, gzip ? node->gzip.size() : node->body.size(), "application/octet-stream",
             [node, gzip](size_t offset, size_t length, httplib::DataSink& sink) {
               const std::string& bytes = gzip ? node->gzip : node->body;
               return sink.write(bytes.data() + offset, length);
             });
}

// 8 and 0.5, not 8.000000 and 0.500000.
std::string ShortNumber(double v) {
  char buffer[32];
  std::snprintf(buffer, sizeof(buffer), "%g", v);
  return buffer;
}

double NumberParam(const httplib::Request& req, const char* name, double fallback, double lo,
                   double hi) {
  const std::string text = Param(req, name);
  if (text.empty()) {
    if (std::isnan(fallback))
      throw ApiError(400, "bad_param", std::string("query parameter '") + name + "' is required");
    return fallback;
  }
  char* end = nullptr;
  errno = 0;
  const double v = std::strtod(text.c_str(), &end);
  if (end != text.c_str() + text.size() || errno == ERANGE || !std::isfinite(v) || v < lo || v > hi)
    throw ApiError(400, "bad_param",
                   std::string("query parameter '") + name + "' must be a number in [" +
                       ShortNumber(lo) + ", " + ShortNumber(hi) + "], got '" + text + "'");
  return v;
}

// The last few decoded images: a provenance panel asks for several crops of
// the same image in a row.
// Decoded source images by path and modification time, bounded in bytes.
class ImageCache {
 public:
  std::shared_ptr<const cv::Mat> Get(const std::string& path) {
    std::error_code ec;
    const auto mtime = std::filesystem::last_write_time(path, ec);
    if (ec) throw ApiError(404, "not_found", "the image file is missing");
    const std::string key = path + "@" + std::to_string(mtime.time_since_epoch().count());
    return images_.GetOrLoad(key, [&](size_t* bytes) {
      auto image = std::make_shared<const cv::Mat>(DecodeImageFile(path, cv::IMREAD_COLOR));
      if (image->empty()) throw ApiError(400, "bad_image", "the image cannot be decoded");
      *bytes = image->total() * image->elemSize();
      return image;
    });
  }

 private:
  static constexpr size_t kBytes = size_t{256} << 20;  // ~36 decoded 1920x1200 images
  LruCache<std::string, cv::Mat> images_{kBytes};
};

// size x size source pixels around (u, v) (outside the image: gray), each
// drawn as zoom x zoom screen pixels, the pixel ringed and cross-haired.
cv::Mat Crop(const cv::Mat& image, double u, double v, int size, int zoom) {
  const int x0 = static_cast<int>(std::floor(u)) - size / 2;
  const int y0 = static_cast<int>(std::floor(v)) - size / 2;
  cv::Mat crop(size, size, image.type(), cv::Scalar(96, 96, 96));
  const cv::Rect want(x0, y0, size, size);
  const cv::Rect have = want & cv::Rect(0, 0, image.cols, image.rows);
  if (have.area() > 0) image(have).copyTo(crop(have - want.tl()));
  cv::Mat out;
  cv::resize(crop, out, cv::Size(size * zoom, size * zoom), 0, 0, cv::INTER_NEAREST);
  // Pixel (i, j) covers [i, i + 1) in image coordinates (OpenCV centres
  // pixels on integers, hence + 0.5).
  const cv::Point2d c((u - x0 + 0.5) * zoom, (v - y0 + 0.5) * zoom);
  const int r = std::max(6, zoom * 2);
  const int shift = 4;  // sub-pixel drawing: coordinates * 16
  auto P = [&](double x, double y) { return cv::Point(int(x * 16), int(y * 16)); };
  for (const auto& [color, thick] :
       {std::pair{cv::Scalar(255, 255, 255), 3}, std::pair{cv::Scalar(0, 0, 255), 1}}) {
    cv::circle(out, P(c.x, c.y), r * 16, color, thick, cv::LINE_AA, shift);
    cv::line(out, P(c.x - 3 * r, c.y), P(c.x - r, c.y), color, thick, cv::LINE_AA, shift);
    cv::line(out, P(c.x + r, c.y), P(c.x + 3 * r, c.y), color, thick, cv::LINE_AA, shift);
    cv::line(out, P(c.x, c.y - 3 * r), P(c.x, c.y - r), color, thick, cv::LINE_AA, shift);
    cv::line(out, P(c.x, c.y + r), P(c.x, c.y + 3 * r), color, thick, cv::LINE_AA, shift);
  }
  return out;
}

}  // namespace

namespace {

using SharedServers = std::shared_ptr<TileServers>;

// hierarchy.json and its chunks: what the viewer's octree loads first.
void AddHierarchyRoutes(Router& router, DaemonContext& ctx, const SharedServers& servers) {
  auto hierarchies = std::make_shared<PayloadCache>(size_t{32} << 20);
  router.Add("GET", "/api/v1/sessions/{sid}/tiles/hierarchy.json",
             [&ctx, servers, hierarchies](const httplib::Request& req, httplib::Response& res,
                                          const httplib::ContentReader*) {
               auto server = servers->Get(*ctx.store, req.matches[1]);
               const std::string json = server->HierarchyJson();
               char etag[32];
               std::snprintf(etag, sizeof(etag), "\"h%016zx\"", std::hash<std::string>{}(json));
               if (NotModified(req, res, etag)) return;
               SendPayload(req, res, hierarchies->Get(etag, json), "application/json");
             });

  // Chunks are small (8 kB for 200 nodes) but many viewers poll them while a
  // session processes: compressed once per content, like the hierarchy.
  auto chunks = std::make_shared<PayloadCache>(size_t{8} << 20);
  router.Add("GET", "/api/v1/sessions/{sid}/tiles/hierarchy/{key}.bin",
             [&ctx, servers, chunks](const httplib::Request& req, httplib::Response& res,
                                     const httplib::ContentReader*) {
               const std::string key = req.matches[2];
               CheckNodeKey(key);
               auto server = servers->Get(*ctx.store, req.matches[1]);
               const auto body = server->HierarchyChunk(key);  // NotFound: 404
               char etag[32];
               std::snprintf(etag, sizeof(etag), "\"c%016zx\"", std::hash<std::string>{}(*body));
               res.set_header("ETag", etag);
               // Versions inside change while the session processes: revalidate.
               res.set_header("Cache-Control", "no-cache");
               res.set_header("Vary", "Accept-Encoding");
               if (MatchesEtag(req, etag)) {
                 res.status = 304;
                 return;
               }
               SendPayload(req, res, chunks->Get(etag, *body), "application/octet-stream");
             });
}

// One LOD node's points and colors, immutable under its version.
void AddNodeRoute(Router& router, DaemonContext& ctx, const SharedServers& servers) {
  router.Add("GET", "/api/v1/sessions/{sid}/tiles/nodes/{key}.bin",
             [&ctx, servers](const httplib::Request& req, httplib::Response& res,
                             const httplib::ContentReader*) {
               const std::string key = req.matches[2];
               CheckNodeKey(key);
               const MergeMode mode = ModeParam(req);
               auto server = servers->Get(*ctx.store, req.matches[1]);
               const std::string version = server->NodeVersion(key);
               if (version.empty())
                 throw ApiError(404, "not_found", "no LOD node '" + key + "' in this session");
               const std::string etag = storage::TileServer::Etag(version, mode);
               // A URL naming the current version (?v=, from hierarchy.json) never
               // changes content; without it the client revalidates every time.
               const bool pinned = Param(req, "v") == version;
               res.set_header("ETag", etag);
               res.set_header("Cache-Control",
                              pinned ? "public, max-age=31536000, immutable" : "no-cache");
               res.set_header("Vary", "Accept-Encoding");
               if (MatchesEtag(req, etag)) {
                 res.status = 304;
                 return;
               }
               const auto node = server->Node(key, mode);
               // Ranges address the identity bytes: a client resuming a node with
               // Range gets the same offsets whatever its Accept-Encoding.
               const bool gzip =
                   !node->gzip.empty() && AcceptsGzip(req) && !req.has_header("Range");
               if (gzip) res.set_header("Content-Encoding", "gzip");
               res.set_header("X-Node-Points", std::to_string(node->points));
               // Where the bytes came from: "file" (built at merge), "encoded"
               // (from the tiles, on this request or an earlier one).
               res.set_header("X-Node-Source", node->from_file ? "file" : "encoded");
               SendShared(req, res, node, gzip);
             });
}

// The Potree 2.0 layout (storage/viewer/tile_server.h), for existing Potree
// viewers: metadata.json and hierarchy.bin are fixed per ingest;
// octree.bin is encoded node by node from the current colors as a client
// reads it (Potree asks for one node per Range request).
void AddPotreeRoutes(Router& router, DaemonContext& ctx, const SharedServers& servers) {
  router.Add("GET", "/api/v1/sessions/{sid}/potree/metadata.json",
             [&ctx, servers](const httplib::Request& req, httplib::Response& res,
                             const httplib::ContentReader*) {
               auto server = servers->Get(*ctx.store, req.matches[1]);
               const std::string etag = "\"pm" + server->identity() + "\"";
               if (NotModified(req, res, etag)) return;
               res.set_content(server->Potree().metadata, "application/json");
             });
  router.Add("GET", "/api/v1/sessions/{sid}/potree/hierarchy.bin",
             [&ctx, servers](const httplib::Request& req, httplib::Response& res,
                             const httplib::ContentReader*) {
               auto server = servers->Get(*ctx.store, req.matches[1]);
               const std::string etag = "\"ph" + server->identity() + "\"";
               if (NotModified(req, res, etag)) return;
               const std::string& bytes = server->Potree().hierarchy;  // lives with the server
               SendRanged(req, res, bytes.size(), "application/octet-stream",
                          [server, &bytes](size_t offset, size_t length, httplib::DataSink& sink) {
                            return sink.write(bytes.data() + offset, length);
                          });
             });
  router.Add("GET", "/api/v1/sessions/{sid}/potree/octree.bin",
             [&ctx, servers](const httplib::Request& req, httplib::Response& res,
                             const httplib::ContentReader*) {
               const MergeMode mode = ModeParam(req);
               auto server = servers->Get(*ctx.store, req.matches[1]);
               const auto& offsets = server->Potree().offsets;
               // Colors change while the session processes: no ETag, revalidate.
               res.set_header("Cache-Control", "no-cache");
               struct Current {
                 size_t index = SIZE_MAX;
                 std::string bytes;
               };
               auto current = std::make_shared<Current>();
               SendRanged(req, res, offsets.back(), "application/octet-stream",
                          [server, &offsets, current, mode](size_t offset, size_t length,
                                                            httplib::DataSink& sink) {
                            const size_t i =
                                size_t(std::upper_bound(offsets.begin(), offsets.end(), offset) -
                                       offsets.begin()) -
                                1;
                            if (i != current->index) {
                              current->bytes = server->PotreeNode(i, mode);
                              current->index = i;
                            }
                            const size_t from = offset - offsets[i];
                            const size_t n = std::min<size_t>(length, current->bytes.size() - from);
                            return sink.write(current->bytes.data() + from, n);
                          });
             });
}

// A zoomed crop of an uploaded image around a pixel (the provenance panel).
void AddCropRoute(Router& router, DaemonContext& ctx) {
  auto images = std::make_shared<ImageCache>();
  router.Add("GET", "/api/v1/sessions/{sid}/images/{name}/crop",
             [&ctx, images](const httplib::Request& req, httplib::Response& res,
                            const httplib::ContentReader*) {
               const std::string name = req.matches[2];
               if (!service::SessionStore::ValidFileName(name))
                 throw ApiError(400, "bad_name",
                                "image name '" + name + "' must be a plain file name");
               const double u = NumberParam(req, "u", NAN, -1e6, 1e6);
               const double v = NumberParam(req, "v", NAN, -1e6, 1e6);
               const int size = static_cast<int>(NumberParam(req, "size", 64, 8, 512));
               const int zoom = static_cast<int>(NumberParam(req, "zoom", 4, 1, 16));
               std::string format = Param(req, "format");
               if (format.empty()) format = "png";
               if (format != "png" && format != "jpeg")
                 throw ApiError(400, "bad_param", "query parameter 'format' must be png or jpeg");
               const std::shared_ptr<const cv::Mat> decoded =
                   images->Get(ctx.store->ImageFilePath(req.matches[1], name));
               const cv::Mat& image = *decoded;
               if (u < -size || v < -size || u > image.cols + size || v > image.rows + size)
                 throw ApiError(400, "bad_param", "pixel (u, v) lies outside the image");
               std::vector<uchar> bytes;
               cv::imencode(format == "png" ? ".png" : ".jpg", Crop(image, u, v, size, zoom), bytes,
                            format == "png" ? std::vector<int>{cv::IMWRITE_PNG_COMPRESSION, 3}
                                            : std::vector<int>{cv::IMWRITE_JPEG_QUALITY, 90});
               res.set_header("Cache-Control", "private, max-age=300");
               res.status = 200;
               res.set_content(std::string(bytes.begin(), bytes.end()),
                               format == "png" ? "image/png" : "image/jpeg");
             });
}

}  // namespace

void AddTileRoutes(Router& router, DaemonContext& ctx) {
  auto servers = std::make_shared<TileServers>();
  AddHierarchyRoutes(router, ctx, servers);
  AddNodeRoute(router, ctx, servers);
  AddPotreeRoutes(router, ctx, servers);
  AddCropRoute(router, ctx);
}

}  // namespace limner::daemon
