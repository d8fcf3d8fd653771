#include "storage/viewer/tile_server.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <thread>
#include <type_traits>
#include <utility>

#include "engine/core/check.h"
#include "storage/candidate_store.h"
#include "storage/errors.h"
#include "storage/lod.h"
#include "storage/store_layout.h"
#include "storage/tile_cache.h"
#include "storage/tile_store.h"

namespace limner::storage {
namespace {

constexpr uint32_t kHeaderBytes = 64;

// Nodes and tiles as one integer: depth and three 19-bit cell coordinates
// (enough for 2^19 nodes per axis: a 16 m tile grid 8,000 km wide).
uint64_t PackNode(int depth, int64_t x, int64_t y, int64_t z) {
  return (uint64_t(depth) << 57) | (uint64_t(x) << 38) | (uint64_t(y) << 19) | uint64_t(z);
}

uint64_t Mix(uint64_t h, uint64_t v) {  // splitmix-style combine
  h ^= v + 0x9e3779b97f4a7c15ull + (h << 6) + (h >> 2);
  h ^= h >> 31;
  h *= 0xbf58476d1ce4e5b9ull;
  h ^= h >> 27;
  return h;
}

std::string Hex(uint64_t v) {
  char buf[17];
  std::snprintf(buf, sizeof(buf), "%016llx", static_cast<unsigned long long>(v));
  return buf;
}

int64_t MtimeNs(const struct stat& st) {
  return int64_t(st.st_mtim.tv_sec) * 1000000000 + st.st_mtim.tv_nsec;
}

// 0 when the path does not exist.
uint64_t FileVersion(const std::string& path) {
  struct stat st;
  if (::stat(path.c_str(), &st) != 0) return 0;
  return Mix(Mix(Mix(uint64_t(MtimeNs(st)), uint64_t(st.st_size)), uint64_t(st.st_ino)), 1);
}

// Hash of a small file's content, 0 when it does not exist: merges rewrite
// colors/state.bin with the same gains, which must not look like a change.
uint64_t ContentVersion(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return 0;
  const std::string s((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  return Mix(Checksum64(s.data(), s.size()), s.size() + 1);
}

int64_t DirMtimeNs(const std::string& path) {
  struct stat st;
  return ::stat(path.c_str(), &st) == 0 ? MtimeNs(st) : 0;
}

int64_t WallNs() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

// CandidateStore::ReadMerged(tile, mode) is being added next to
// ReadMerged(tile) (the stored mode only); use it as soon as it exists.
template <typename S, typename = void>
struct HasModeRead : std::false_type {};
template <typename S>
struct HasModeRead<
    S, std::void_t<decltype(std::declval<const S&>().ReadMerged(uint32_t{}, MergeMode{}))>>
    : std::true_type {};

template <typename S>
MergedTileColors ReadMergedIn(const S& store, uint32_t tile, MergeMode mode) {
  if constexpr (HasModeRead<S>::value) {
    return store.ReadMerged(tile, mode);
  } else {
    (void)mode;
    return store.ReadMerged(tile);
  }
}

size_t Pad4(size_t n) { return (n + 3) & ~size_t{3}; }

void AppendBox(nlohmann::json* out, const Eigen::AlignedBox3d& b) {
  *out = {b.min().x(), b.min().y(), b.min().z(), b.max().x(), b.max().y(), b.max().z()};
}

// Byte offsets of the arrays of a node of `count` points (format above).
struct NodeLayout {
  explicit NodeLayout(size_t count)
      : pos(kHeaderBytes),
        rgb(pos + Pad4(6 * count)),
        img(rgb + Pad4(3 * count)),
        score(img + Pad4(2 * count)),
        index(score + Pad4(count)),
        total(index + 4 * count) {}
  size_t pos, rgb, img, score, index, total;
};

// Fills one node body point by point; shared by on-request encoding and
// BuildNodeFiles so both give the same bytes.
struct PointWriter {
  PointWriter(std::string* body, size_t count, const Eigen::Vector3d& node_origin,
              double node_scale, float lo, float hi)
      : layout(count), origin(node_origin), scale(node_scale), gray_lo(lo), gray_hi(hi) {
    body->assign(layout.total, '\0');
    p = body->data();
  }
  void Put(size_t k, const TileData& tile, uint32_t i, const std::vector<uint8_t>& rgb,
           const std::vector<uint16_t>& image, const std::vector<uint8_t>& score) {
    auto* q = reinterpret_cast<uint16_t*>(p + layout.pos);
    auto* out_rgb = reinterpret_cast<uint8_t*>(p + layout.rgb);
    auto* out_img = reinterpret_cast<uint16_t*>(p + layout.img);
    auto* out_score = reinterpret_cast<uint8_t*>(p + layout.score);
    auto* out_index = reinterpret_cast<uint32_t*>(p + layout.index);
    const Eigen::Vector3d rel = tile.World(i) - origin;
    for (int a = 0; a < 3; ++a)
      q[3 * k + a] = uint16_t(std::clamp<long>(std::lround(rel[a] / scale), 0, 65535));
    out_index[k] = tile.source_index[i];
    if (!rgb.empty() && image[i] != kNoImage) {
      std::memcpy(out_rgb + 3 * k, &rgb[3 * i], 3);
      out_img[k] = image[i];
      out_score[k] = score[i];
      ++colored;
    } else {
      const float gray_scale = 255.0f / (gray_hi - gray_lo);
      const float in = tile.intensity.empty() ? gray_hi * 0.6f + gray_lo * 0.4f : tile.intensity[i];
      const uint8_t gray = uint8_t(std::clamp((in - gray_lo) * gray_scale, 0.0f, 255.0f));
      out_rgb[3 * k] = out_rgb[3 * k + 1] = out_rgb[3 * k + 2] = gray;
      out_img[k] = kNoImage;
      out_score[k] = 0;
    }
  }
  void Header(uint32_t count) {
    const uint32_t header_u32[3] = {count, colored ? 1u : 0u, kHeaderBytes};
    std::memcpy(p, "LMN1", 4);
    std::memcpy(p + 4, header_u32, 12);
    const double o[4] = {origin.x(), origin.y(), origin.z(), scale};
    std::memcpy(p + 16, o, 32);
    std::memcpy(p + 48, &colored, 4);
  }
  NodeLayout layout;
  Eigen::Vector3d origin;
  double scale;
  float gray_lo, gray_hi;
  char* p = nullptr;
  uint32_t colored = 0;
};

// tmp + fsync + rename with a name unique per thread: the daemon's HTTP
// threads and a merge job may write the same node file at once.
bool WriteFileReplacing(const std::string& path, const std::string& content) {
  static std::atomic<uint64_t> counter{0};
  std::ostringstream tmp;
  tmp << path << ".tmp." << ::getpid() << "." << ++counter;
  const std::string t = tmp.str();
  const int fd = ::open(t.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) return false;
  size_t done = 0;
  while (done < content.size()) {
    const ssize_t w = ::write(fd, content.data() + done, content.size() - done);
    if (w <= 0) break;
    done += size_t(w);
  }
  const bool ok = done == content.size() && ::fsync(fd) == 0;
  ::close(fd);
  if (!ok || std::rename(t.c_str(), path.c_str()) != 0) {
    std::remove(t.c_str());
    return false;
  }
  return true;
}

constexpr char kNodeFileSuffix[] = ".lmn";

}  // namespace

struct TileServer::Versions {
  std::unordered_map<uint32_t, uint64_t> tile;  // tile id -> colors version
  std::unordered_map<uint64_t, uint64_t> node;  // nodes at depth <= tile depth
  uint64_t state = 0;  // colors/state.bin: the gains and mode of the stored merge
  size_t colored_tiles = 0;
  mutable std::string hierarchy;  // JSON, filled on first request
  mutable std::mutex hierarchy_mutex;
  // Encoded hierarchy chunks by root key, filled on request.
  mutable std::unordered_map<std::string, std::shared_ptr<const std::string>> chunks;
  mutable std::mutex chunks_mutex;
};

struct TileServer::TileColors {
  uint64_t version = 0;
  std::vector<uint8_t> rgb;  // 3 per point; empty = tile not colored
  std::vector<uint16_t> image;
  std::vector<uint8_t> score;
  size_t bytes() const { return rgb.size() + image.size() * 2 + score.size() + 64; }
};

// Geometry that never changes for one ingest: which tile each node lies in
// and tight bounds (node cube clipped to the union of its tiles' points).
struct TileServer::TileGeometry {
  std::unordered_map<uint64_t, uint32_t> tile_of_node;  // at the tile depth
  std::unordered_map<uint64_t, Eigen::AlignedBox3d> coarse_bounds;
};

namespace {

// The node cube clipped to the bounds of the points of the tiles it covers:
// a street map's cubes are mostly air, and the viewer culls and ranks
// nodes by these.
Eigen::AlignedBox3d TightBounds(const LodGeometry& g,
                                const std::unordered_map<uint64_t, Eigen::AlignedBox3d>& coarse,
                                const LodNode& n) {
  const double size = g.NodeSize(n.depth);
  const Eigen::Vector3d lo = g.cube_origin + Eigen::Vector3d(n.x, n.y, n.z) * size;
  const Eigen::AlignedBox3d cube(lo, lo + Eigen::Vector3d::Constant(size));
  Eigen::AlignedBox3d tight = cube;
  const int s = std::max(0, n.depth - g.tile_depth);
  const int d = std::min(n.depth, g.tile_depth);
  const auto it = coarse.find(PackNode(d, n.x >> s, n.y >> s, n.z >> s));
  if (it != coarse.end()) tight = cube.intersection(it->second);
  if (tight.isEmpty()) tight = cube;
  return tight;
}

}  // namespace

// Parent-child links of the node table in octant order, for hierarchy
// chunks: built once per ingest (a few ms for 25 k nodes).
struct TileServer::Tree {
  std::vector<std::array<int32_t, 8>> children;  // node index per octant, -1 = none
  std::vector<std::array<float, 6>> bounds;      // tight, relative to cube_origin
  std::unordered_map<uint64_t, uint32_t> index;  // PackNode -> node index
};

const TileServer::Tree& TileServer::tree() {
  std::call_once(tree_once_, [this] {
    auto t = std::make_unique<Tree>();
    const LodGeometry& g = lod_->geometry();
    const auto& nodes = lod_->nodes();
    t->children.assign(nodes.size(), {-1, -1, -1, -1, -1, -1, -1, -1});
    t->bounds.resize(nodes.size());
    for (size_t i = 0; i < nodes.size(); ++i) {
      const LodNode& n = nodes[i];
      t->index[PackNode(n.depth, n.x, n.y, n.z)] = uint32_t(i);
      const Eigen::AlignedBox3d b = TightBounds(g, geo_->coarse_bounds, n);
      for (int a = 0; a < 3; ++a) {
        t->bounds[i][a] = float(b.min()[a] - g.cube_origin[a]);
        t->bounds[i][3 + a] = float(b.max()[a] - g.cube_origin[a]);
      }
    }
    for (size_t i = 0; i < nodes.size(); ++i) {
      const LodNode& n = nodes[i];
      if (n.depth == 0) continue;
      const auto it = t->index.find(PackNode(n.depth - 1, n.x >> 1, n.y >> 1, n.z >> 1));
      if (it == t->index.end()) continue;
      t->children[it->second][((n.x & 1) << 2) | ((n.y & 1) << 1) | (n.z & 1)] = int32_t(i);
    }
    tree_ = std::move(t);
  });
  return *tree_;
}

std::string TileServer::StoreIdentity(const std::string& dir) {
  const uint64_t v = FileVersion(StoreLayout(dir).lod_refs());
  return v ? Hex(v) : "";
}

TileServer::TileServer(const std::string& dir, TileServerOptions options)
    : dir_(dir),
      options_(std::move(options)),
      nodes_(options_.node_cache_bytes),
      colors_(options_.tile_cache_bytes / 2) {
  identity_ = StoreIdentity(dir);
  store_ = std::make_unique<TileStore>(dir);
  lod_ = std::make_unique<LodHierarchy>(dir);
  tiles_ = std::make_unique<TileCache>(*store_, options_.tile_cache_bytes / 2);
  candidates_ = std::make_unique<CandidateStore>(*store_, tiles_.get());
  LIMNER_CHECK(!identity_.empty(), dir << ": no LOD references");

  // Tile grid cell of every tile, and coarse bounds from the tiles' bounds.
  const LodGeometry& g = lod_->geometry();
  geo_ = std::make_unique<TileGeometry>();
  TileGeometry* geo = geo_.get();
  const double ts = g.NodeSize(g.tile_depth);
  for (const TileInfo& t : store_->tiles()) {
    const Eigen::Vector3d c = (t.origin - g.cube_origin) / ts;
    const int64_t tx = std::llround(c.x()), ty = std::llround(c.y()), tz = std::llround(c.z());
    geo->tile_of_node[PackNode(g.tile_depth, tx, ty, tz)] = t.id;
    for (int d = 0; d <= g.tile_depth; ++d) {
      const int s = g.tile_depth - d;
      geo->coarse_bounds[PackNode(d, tx >> s, ty >> s, tz >> s)].extend(t.bounds);
    }
  }

  // Gray for uncolored points: the 1st-99th intensity percentiles of a
  // sample of tiles, so one bright reflector does not darken the map. The
  // sample reads 16 whole tiles (seconds on a 100 M map, before the first
  // node), so BuildNodeFiles records it for the next server of this ingest.
  {
    std::ifstream in(StoreLayout(dir_).gray_nodes());
    std::string id;
    float lo = 0, hi = 0;
    if (in >> id >> lo >> hi && id == identity_ && hi > lo) {
      gray_lo_ = lo;
      gray_hi_ = hi;
      gray_known_ = true;
    }
  }
  if (!gray_known_ && store_->has_intensity() && !store_->tiles().empty()) {
    std::vector<float> sample;
    const auto& all = store_->tiles();
    const size_t step = std::max<size_t>(1, all.size() / 16);
    // Tiles are read whole: stop at ~4 M points (a 100 M map has tiles of
    // millions), which still spreads the sample over several tiles.
    uint64_t read = 0;
    for (size_t i = 0; i < all.size() && read < 4'000'000; i += step) {
      const auto tile = tiles_->Get(all[i].id);
      read += tile->size();
      const size_t k = std::max<size_t>(1, tile->intensity.size() / 4000);
      for (size_t j = 0; j < tile->intensity.size(); j += k) sample.push_back(tile->intensity[j]);
    }
    if (!sample.empty()) {
      std::sort(sample.begin(), sample.end());
      gray_lo_ = sample[sample.size() / 100];
      gray_hi_ = sample[sample.size() * 99 / 100];
      if (!(gray_hi_ > gray_lo_)) gray_hi_ = gray_lo_ + 1;
      WriteGray();
    }
  }
}

TileServer::~TileServer() = default;

void TileServer::WriteGray() const {
  std::error_code ec;
  std::filesystem::create_directories(StoreLayout(dir_).nodes_dir(), ec);
  std::ostringstream gray;
  gray.precision(9);
  gray << identity_ << " " << gray_lo_ << " " << gray_hi_ << "\n";
  WriteFileReplacing(StoreLayout(dir_).gray_nodes(), gray.str());  // a cache: may fail
}

std::shared_ptr<const TileServer::Versions> TileServer::CurrentVersions() {
  // A directory's mtime changes whenever a file is renamed into it, which is
  // how every colors file and candidate block is written: two stats tell
  // whether any tile may have changed. Timestamps are coarse (a few ms), so
  // a snapshot taken within 2 s of the last change is rechecked (at most
  // every 250 ms) instead of trusted.
  const int64_t colors_ns = DirMtimeNs(StoreLayout(dir_).colors_dir());
  const int64_t cand_ns = DirMtimeNs(StoreLayout(dir_).candidates_dir());
  std::unique_lock<std::mutex> lock(versions_mutex_, std::defer_lock);
  if (versions_) {
    if (!lock.try_lock()) return versions_;  // another thread is rescanning
  } else {
    lock.lock();
  }
  const int64_t now = WallNs();
  const bool same = colors_ns == gate_colors_ns_ && cand_ns == gate_candidates_ns_;
  if (versions_ && same && gate_stable_) return versions_;
  if (versions_ && now - last_scan_ns_ < 250000000 && same) return versions_;

  auto v = std::make_shared<Versions>();
  const LodGeometry& g = lod_->geometry();
  const TileGeometry* geo = geo_.get();
  v->state = ContentVersion(StoreLayout(dir_).colors_state());
  for (const auto& [packed, tile] : geo->tile_of_node) {
    const uint64_t cv = FileVersion(StoreLayout(dir_).colors(tile));
    const uint64_t bv = FileVersion(StoreLayout(dir_).candidate_dir(tile));
    if (cv) ++v->colored_tiles;
    const uint64_t tv = (cv | bv) ? Mix(cv, bv) : 0;  // 0: nothing colored the tile yet
    v->tile[tile] = tv;
    const int64_t tx = (packed >> 38) & 0x7ffff, ty = (packed >> 19) & 0x7ffff,
                  tz = packed & 0x7ffff;
    for (int d = 0; d <= g.tile_depth; ++d) {
      const int s = g.tile_depth - d;
      // XOR of per-tile hashes: order independent, so one pass suffices.
      v->node[PackNode(d, tx >> s, ty >> s, tz >> s)] ^= Mix(tile, tv);
    }
  }
  versions_ = v;
  gate_colors_ns_ = colors_ns;
  gate_candidates_ns_ = cand_ns;
  gate_stable_ = now - std::max(colors_ns, cand_ns) > 2000000000;
  last_scan_ns_ = now;
  return versions_;
}

std::string TileServer::VersionOf(const LodNode& n, const Versions& v) const {
  const LodGeometry& g = lod_->geometry();
  uint64_t nv = 0;
  if (n.depth <= g.tile_depth) {
    const auto it = v.node.find(PackNode(n.depth, n.x, n.y, n.z));
    if (it != v.node.end()) nv = it->second;
  } else {
    const int s = n.depth - g.tile_depth;
    const auto it = geo_->tile_of_node.find(PackNode(g.tile_depth, n.x >> s, n.y >> s, n.z >> s));
    if (it != geo_->tile_of_node.end()) nv = Mix(it->second, v.tile.at(it->second));
  }
  uint64_t h = Mix(std::stoull(identity_, nullptr, 16), nv);
  h = Mix(h, v.state);  // other modes re-merge with the recorded gains
  h = Mix(h, kNodeFormatVersion);
  return Hex(h);
}

std::string TileServer::Etag(const std::string& version, MergeMode mode) {
  return "\"" + Hex(Mix(std::stoull(version, nullptr, 16), uint64_t(mode) + 1)) + "\"";
}

std::string TileServer::HierarchyJson() {
  const auto v = CurrentVersions();
  std::lock_guard<std::mutex> lock(v->hierarchy_mutex);
  if (!v->hierarchy.empty()) return v->hierarchy;

  const LodGeometry& g = lod_->geometry();
  const TileGeometry& geo = *geo_;
  const auto& nodes = lod_->nodes();
  std::unordered_map<uint64_t, size_t> index;
  for (size_t i = 0; i < nodes.size(); ++i)
    index[PackNode(nodes[i].depth, nodes[i].x, nodes[i].y, nodes[i].z)] = i;
  std::vector<std::vector<size_t>> children(nodes.size());
  for (size_t i = 0; i < nodes.size(); ++i) {
    const LodNode& n = nodes[i];
    if (n.depth == 0) continue;
    const auto it = index.find(PackNode(n.depth - 1, n.x >> 1, n.y >> 1, n.z >> 1));
    if (it != index.end()) children[it->second].push_back(i);
  }
  nlohmann::json out;
  out["format"] = kNodeFormatVersion;
  out["identity"] = identity_;
  out["geometry"] = {{"cube_origin", {g.cube_origin.x(), g.cube_origin.y(), g.cube_origin.z()}},
                     {"cube_size", g.cube_size},
                     {"spacing", g.Spacing(0)},
                     {"grid", g.grid},
                     {"tile_depth", g.tile_depth}};
  out["points"] = store_->point_count();
  out["tiles"] = store_->tiles().size();
  out["colored_tiles"] = v->colored_tiles;
  out["per_mode_colors"] = HasModeRead<CandidateStore>::value;
  out["modes"] = {"reliability", "first", "mean"};
  nlohmann::json list = nlohmann::json::array();
  for (size_t i = 0; i < nodes.size(); ++i) {
    const LodNode& n = nodes[i];
    nlohmann::json node = {{"key", n.Key()}, {"points", n.num_points}};
    AppendBox(&node["bounds"], TightBounds(g, geo.coarse_bounds, n));
    nlohmann::json kids = nlohmann::json::array();
    for (size_t c : children[i]) kids.push_back(nodes[c].Key());
    node["children"] = std::move(kids);
    node["version"] = VersionOf(n, *v);
    list.push_back(std::move(node));
  }
  out["nodes"] = std::move(list);
  v->hierarchy = out.dump();
  return v->hierarchy;
}

// Breadth first: a node's children follow each other in octant order, so
// a reader assigns keys from the masks alone (Potree 2.0 reads its
// hierarchy.bin chunks the same way).
std::vector<uint32_t> TileServer::ChunkOrder(uint32_t root_index) {
  const Tree& t = tree();
  const auto& nodes = lod_->nodes();
  std::vector<uint32_t> order{root_index};
  const int last = nodes[root_index].depth + kChunkLevels;
  for (size_t k = 0; k < order.size(); ++k) {
    const uint32_t i = order[k];
    if (nodes[i].depth == last) continue;
    for (int32_t c : t.children[i])
      if (c >= 0) order.push_back(uint32_t(c));
  }
  return order;
}

std::shared_ptr<const std::string> TileServer::HierarchyChunk(const std::string& key) {
  const LodNode* root = lod_->Find(key);
  if (!root || root->depth % kChunkLevels != 0)
    throw NotFound("no hierarchy chunk '" + key + "': chunks start at nodes of depth 0, " +
                   std::to_string(kChunkLevels) + ", " + std::to_string(2 * kChunkLevels) +
                   ", ... of this session's tile store");
  const auto v = CurrentVersions();
  {
    std::lock_guard<std::mutex> lock(v->chunks_mutex);
    const auto it = v->chunks.find(key);
    if (it != v->chunks.end()) return it->second;
  }
  const Tree& t = tree();
  const LodGeometry& g = lod_->geometry();
  const auto& nodes = lod_->nodes();
  const uint32_t root_index = uint32_t(root - nodes.data());
  const int last = root->depth + kChunkLevels;
  const std::vector<uint32_t> order = ChunkOrder(root_index);
  auto body =
      std::make_shared<std::string>(kChunkHeaderBytes + kChunkRecordBytes * order.size(), '\0');
  char* p = body->data();
  std::memcpy(p, "LMH1", 4);
  const uint32_t head[3] = {uint32_t(order.size()), kChunkRecordBytes, kChunkHeaderBytes};
  std::memcpy(p + 4, head, 12);
  const double geom[4] = {g.cube_origin.x(), g.cube_origin.y(), g.cube_origin.z(), g.cube_size};
  std::memcpy(p + 16, geom, 32);
  const uint32_t grid[2] = {uint32_t(g.grid), uint32_t(kChunkLevels)};
  std::memcpy(p + 48, grid, 8);
  const uint64_t totals[2] = {std::stoull(identity_, nullptr, 16), store_->point_count()};
  std::memcpy(p + 56, totals, 16);
  const uint32_t counts[3] = {uint32_t(nodes.size()), uint32_t(store_->tiles().size()),
                              uint32_t(v->colored_tiles)};
  std::memcpy(p + 72, counts, 12);
  for (size_t k = 0; k < order.size(); ++k) {
    const uint32_t i = order[k];
    const LodNode& n = nodes[i];
    char* r = p + kChunkHeaderBytes + kChunkRecordBytes * k;
    uint8_t mask = 0;
    for (int o = 0; o < 8; ++o)
      if (t.children[i][o] >= 0) mask |= uint8_t(1u << o);
    r[0] = char(mask == 0 ? 1 : n.depth == last ? 2 : 0);
    r[1] = char(mask);
    std::memcpy(r + 4, &n.num_points, 4);
    const uint64_t version = std::stoull(VersionOf(n, *v), nullptr, 16);
    std::memcpy(r + 8, &version, 8);
    std::memcpy(r + 16, t.bounds[i].data(), 24);
  }
  std::lock_guard<std::mutex> lock(v->chunks_mutex);
  return v->chunks.emplace(key, std::move(body)).first->second;
}

const TileServer::PotreeLayout& TileServer::Potree() {
  std::call_once(potree_once_, [this] {
    auto out = std::make_unique<PotreeLayout>();
    const Tree& t = tree();
    const LodGeometry& g = lod_->geometry();
    const auto& nodes = lod_->nodes();
    // octree.bin: the nodes in table order, kPotreeBytesPerPoint a point.
    out->offsets.resize(nodes.size() + 1, 0);
    for (size_t i = 0; i < nodes.size(); ++i)
      out->offsets[i + 1] = out->offsets[i] + uint64_t(nodes[i].num_points) * kPotreeBytesPerPoint;
    // hierarchy.bin: chunk 0-0-0-0 first, then the proxies' chunks in the
    // order they are found; a proxy record points at its chunk.
    std::vector<std::vector<uint32_t>> chunks;
    std::unordered_map<uint32_t, size_t> chunk_of;  // chunk root node -> chunk
    chunks.push_back(ChunkOrder(0));
    chunk_of[0] = 0;
    int max_depth = 0;
    for (size_t c = 0; c < chunks.size(); ++c)
      for (size_t k = 1; k < chunks[c].size(); ++k) {
        const uint32_t i = chunks[c][k];
        max_depth = std::max(max_depth, nodes[i].depth);
        const bool proxy = nodes[i].depth % kChunkLevels == 0 &&
                           std::any_of(t.children[i].begin(), t.children[i].end(),
                                       [](int32_t x) { return x >= 0; });
        if (proxy && !chunk_of.count(i)) {
          chunk_of[i] = chunks.size();
          chunks.push_back(ChunkOrder(i));
        }
      }
    std::vector<uint64_t> chunk_offset(chunks.size() + 1, 0);
    for (size_t c = 0; c < chunks.size(); ++c)
      chunk_offset[c + 1] = chunk_offset[c] + kPotreeRecordBytes * chunks[c].size();
    out->hierarchy.assign(chunk_offset.back(), '\0');
    for (size_t c = 0; c < chunks.size(); ++c)
      for (size_t k = 0; k < chunks[c].size(); ++k) {
        const uint32_t i = chunks[c][k];
        char* r = out->hierarchy.data() + chunk_offset[c] + kPotreeRecordBytes * k;
        uint8_t mask = 0;
        for (int o = 0; o < 8; ++o)
          if (t.children[i][o] >= 0) mask |= uint8_t(1u << o);
        const auto proxy = k > 0 ? chunk_of.find(i) : chunk_of.end();
        uint64_t where[2] = {out->offsets[i], out->offsets[i + 1] - out->offsets[i]};
        uint8_t type = mask == 0 ? 1 : 0;
        if (proxy != chunk_of.end()) {
          type = 2;
          where[0] = chunk_offset[proxy->second];
          where[1] = chunk_offset[proxy->second + 1] - chunk_offset[proxy->second];
        }
        r[0] = char(type);
        r[1] = char(mask);
        std::memcpy(r + 2, &nodes[i].num_points, 4);
        std::memcpy(r + 6, where, 16);
      }
    const Eigen::Vector3d lo = g.cube_origin;
    const Eigen::Vector3d hi = lo + Eigen::Vector3d::Constant(g.cube_size);
    const nlohmann::json box = {{"min", {lo.x(), lo.y(), lo.z()}},
                                {"max", {hi.x(), hi.y(), hi.z()}}};
    nlohmann::json m = {
        {"version", "2.0"},
        {"name", "limner"},
        {"description", "Limner tile store " + identity_ + ", colors in the reliability merge"},
        {"points", store_->point_count()},
        {"projection", ""},
        {"hierarchy",
         {{"firstChunkSize", chunk_offset[1]}, {"stepSize", kChunkLevels}, {"depth", max_depth}}},
        {"offset", {lo.x(), lo.y(), lo.z()}},
        {"scale", {kPotreeScale, kPotreeScale, kPotreeScale}},
        {"spacing", g.Spacing(0)},
        {"boundingBox", box},
        {"encoding", "DEFAULT"},
        {"attributes",
         {{{"name", "position"},
           {"description", ""},
           {"size", 12},
           {"numElements", 3},
           {"elementSize", 4},
           {"type", "int32"},
           {"min", box["min"]},
           {"max", box["max"]}},
          {{"name", "rgb"},
           {"description", ""},
           {"size", 6},
           {"numElements", 3},
           {"elementSize", 2},
           {"type", "uint16"},
           {"min", {0, 0, 0}},
           {"max", {65535, 65535, 65535}}}}}};
    out->metadata = m.dump(2);
    potree_ = std::move(out);
  });
  return *potree_;
}

std::string TileServer::PotreeNode(size_t index, MergeMode mode) {
  const auto& nodes = lod_->nodes();
  LIMNER_CHECK(index < nodes.size(), "no node " << index);
  const auto node = Node(nodes[index].Key(), mode);
  const std::string& b = node->body;
  uint32_t n = 0;
  double o[4];
  std::memcpy(&n, b.data() + 4, 4);
  std::memcpy(o, b.data() + 16, 32);
  const NodeLayout layout(n);
  const double offset[3] = {lod_->geometry().cube_origin.x(), lod_->geometry().cube_origin.y(),
                            lod_->geometry().cube_origin.z()};
  std::string out(size_t(n) * kPotreeBytesPerPoint, '\0');
  for (uint32_t k = 0; k < n; ++k) {
    uint16_t q[3];
    std::memcpy(q, b.data() + layout.pos + 6 * size_t(k), 6);
    int32_t xyz[3];
    for (int a = 0; a < 3; ++a)
      xyz[a] = int32_t(std::llround((o[a] + q[a] * o[3] - offset[a]) / kPotreeScale));
    const auto* rgb = reinterpret_cast<const uint8_t*>(b.data() + layout.rgb + 3 * size_t(k));
    // 8-bit colors as 16-bit (x 257: 255 -> 65535), which Potree expects.
    const uint16_t rgb16[3] = {uint16_t(rgb[0] * 257), uint16_t(rgb[1] * 257),
                               uint16_t(rgb[2] * 257)};
    std::memcpy(&out[size_t(k) * kPotreeBytesPerPoint], xyz, 12);
    std::memcpy(&out[size_t(k) * kPotreeBytesPerPoint + 12], rgb16, 6);
  }
  return out;
}

std::string TileServer::NodeVersion(const std::string& key) {
  const LodNode* n = lod_->Find(key);
  if (!n) return "";
  return VersionOf(*n, *CurrentVersions());
}

std::shared_ptr<const TileServer::TileColors> TileServer::Colors(uint32_t tile, MergeMode mode,
                                                                 uint64_t version) {
  const std::string key =
      std::to_string(tile) + "|" + MergeModeName(mode) + "|" + std::to_string(version);
  if (auto hit = colors_.Find(key)) return hit;
  auto c = std::make_shared<TileColors>();
  c->version = version;
  const size_t n = store_->tile(tile).point_count;
  if (version != 0) {
    const MergedTileColors m = ReadMergedIn(*candidates_, tile, mode);
    // A tile nothing has colored yet may answer empty or all -1.
    bool any = false;
    for (int32_t id : m.image_id) any |= id >= 0;
    if (m.size() == n && any) {
      c->rgb.resize(3 * n);
      c->image.resize(n);
      c->score.resize(n);
      for (size_t i = 0; i < n; ++i) {
        std::memcpy(&c->rgb[3 * i], &m.rgb[i], 3);
        const int32_t id = m.image_id[i];
        c->image[i] = id < 0 ? kNoImage : uint16_t(std::min<int32_t>(id, kNoImage - 1));
        c->score[i] =
            id < 0 ? 0 : uint8_t(std::lround(std::clamp(m.score[i], 0.0f, 1.0f) * 255.0f));
      }
    }
  }
  const size_t bytes = c->bytes();
  return colors_.Insert(key, std::move(c), bytes);
}

// Nodes above the tiles span many of them; a node at the tile depth spans
// one, but encoding it still reads the whole tile (millions of points on a
// 100 M map) for a sample of a few thousand, and the viewer asks for all of
// them right after the root. Both kinds get files; deeper nodes are read
// from their tile on request.
bool TileServer::IsCoarse(const LodNode& n) const { return n.depth <= lod_->geometry().tile_depth; }

std::string TileServer::NodeFilePath(const std::string& key, MergeMode mode,
                                     const std::string& version) const {
  return StoreLayout(dir_).nodes_dir() + "/" + key + "." + MergeModeName(mode) + "." + version +
         kNodeFileSuffix;
}

std::string TileServer::ReadNodeFile(const std::string& path, uint32_t points) const {
  std::ifstream in(path, std::ios::binary);
  if (!in) return "";
  std::string b((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  uint32_t n = 0;
  // A file cut short (a crash before the rename reached the disk) is ignored.
  if (b.size() < kHeaderBytes || std::memcmp(b.data(), "LMN1", 4) != 0) return "";
  std::memcpy(&n, b.data() + 4, 4);
  if (n != points || b.size() != NodeLayout(n).total) return "";
  return b;
}

void TileServer::Finalize(EncodedNode* node) const {
  if (options_.compress) {
    std::string z = options_.compress(node->body);
    if (!z.empty() && z.size() * 10 <= node->body.size() * 9) node->gzip = std::move(z);
  }
}

void TileServer::WriteNodeFile(const std::string& key, MergeMode mode, const EncodedNode& node) {
  std::error_code ec;
  std::filesystem::create_directories(StoreLayout(dir_).nodes_dir(), ec);
  const std::string path = NodeFilePath(key, mode, node.version);
  if (!WriteFileReplacing(path, node.body)) return;  // a cache: failing to write costs only time
  std::lock_guard<std::mutex> lock(files_mutex_);
  std::string& last = written_[key + "|" + MergeModeName(mode)];
  // The version this server wrote before is stale now: keep the directory
  // from growing by one set of coarse nodes per color change.
  if (!last.empty() && last != path) std::remove(last.c_str());
  last = path;
}

std::shared_ptr<const EncodedNode> TileServer::Encode(const LodNode& n, MergeMode mode,
                                                      const Versions& v) {
  static_assert(sizeof(Rgb) == 3, "Rgb is three bytes");
  const LodGeometry& g = lod_->geometry();
  const std::vector<PointRef> refs = lod_->ReadNode(n);
  const size_t count = refs.size();
  const double size = g.NodeSize(n.depth);
  const Eigen::Vector3d origin = g.cube_origin + Eigen::Vector3d(n.x, n.y, n.z) * size;

  auto out = std::make_shared<EncodedNode>();
  out->key = n.Key();
  out->points = uint32_t(count);
  out->version = VersionOf(n, v);
  out->etag = Etag(out->version, mode);
  PointWriter w(&out->body, count, origin, size / 65535.0, gray_lo_, gray_hi_);
  uint32_t cur_tile = ~0u;
  std::shared_ptr<const TileData> tile;
  std::shared_ptr<const TileColors> colors;
  for (size_t k = 0; k < count; ++k) {
    const PointRef& r = refs[k];
    if (r.tile != cur_tile) {  // references come grouped by tile
      cur_tile = r.tile;
      tile = tiles_->Get(r.tile);
      colors = Colors(r.tile, mode, v.tile.count(r.tile) ? v.tile.at(r.tile) : 0);
    }
    LIMNER_CHECK(r.index < tile->size(), "node " << n.Key() << ": reference past tile " << r.tile);
    w.Put(k, *tile, r.index, colors->rgb, colors->image, colors->score);
  }
  w.Header(uint32_t(count));
  Finalize(out.get());
  return out;
}

NodeFilesSummary TileServer::WriteNodeFiles(const std::vector<MergeMode>& modes) {
  namespace fs = std::filesystem;
  const auto start = std::chrono::steady_clock::now();
  NodeFilesSummary summary;
  const auto v = CurrentVersions();
  const LodGeometry& g = lod_->geometry();
  std::error_code ec;
  fs::create_directories(StoreLayout(dir_).nodes_dir(), ec);

  // Every coarse node whose files for the current version are not all
  // there yet, with the slots its references fill, grouped by tile.
  struct Job {
    const LodNode* node;
    std::string version;
    std::vector<EncodedNode> out;  // per mode
    std::vector<PointWriter> writers;
  };
  struct Slot {
    uint32_t job, k, index;
  };
  std::vector<Job> jobs;
  jobs.reserve(lod_->nodes().size());  // writers point into the jobs' bodies
  std::map<uint32_t, std::vector<Slot>> by_tile;
  std::set<std::string> current;  // file names to keep
  for (const LodNode& n : lod_->nodes()) {
    if (!IsCoarse(n)) continue;
    ++summary.nodes;
    const std::string version = VersionOf(n, *v);
    bool have_all = true;
    for (MergeMode m : modes) {
      const std::string path = NodeFilePath(n.Key(), m, version);
      current.insert(fs::path(path).filename().string());
      // The size says the file is whole (it is renamed into place); its
      // name says which colors it holds. Reading every file to check it
      // would cost as much as the coarse levels' share of a rebuild.
      std::error_code size_ec;
      const uintmax_t bytes = fs::file_size(path, size_ec);
      have_all = have_all && !size_ec && bytes == NodeLayout(n.num_points).total;
    }
    if (have_all) continue;
    const std::vector<PointRef> refs = lod_->ReadNode(n);
    const uint32_t j = uint32_t(jobs.size());
    Job& job = jobs.emplace_back();
    job.node = &n;
    job.version = version;
    job.out.resize(modes.size());
    job.writers.reserve(modes.size());
    const double size = g.NodeSize(n.depth);
    const Eigen::Vector3d origin = g.cube_origin + Eigen::Vector3d(n.x, n.y, n.z) * size;
    for (size_t m = 0; m < modes.size(); ++m)
      job.writers.emplace_back(&job.out[m].body, refs.size(), origin, size / 65535.0, gray_lo_,
                               gray_hi_);
    for (size_t k = 0; k < refs.size(); ++k)
      by_tile[refs[k].tile].push_back({j, uint32_t(k), refs[k].index});
    summary.points += refs.size();
  }
  // One read of each tile (and of its colors in each mode) for all levels.
  for (const auto& [tile_id, slots] : by_tile) {
    const auto tile = tiles_->Get(tile_id);
    const uint64_t tv = v->tile.count(tile_id) ? v->tile.at(tile_id) : 0;
    for (size_t m = 0; m < modes.size(); ++m) {
      const auto colors = Colors(tile_id, modes[m], tv);
      for (const Slot& s : slots) {
        LIMNER_CHECK(s.index < tile->size(), "reference past tile " << tile_id);
        jobs[s.job].writers[m].Put(s.k, *tile, s.index, colors->rgb, colors->image, colors->score);
      }
    }
  }
  for (Job& job : jobs) {
    for (size_t m = 0; m < modes.size(); ++m) {
      job.writers[m].Header(job.node->num_points);
      const std::string path = NodeFilePath(job.node->Key(), modes[m], job.version);
      LIMNER_CHECK(WriteFileReplacing(path, job.out[m].body), "cannot write " << path);
      ++summary.files;
      summary.bytes += job.out[m].body.size();
      std::string().swap(job.out[m].body);
    }
  }
  // Older versions (and files of a previous ingest) are of no use any more.
  for (const auto& e : fs::directory_iterator(StoreLayout(dir_).nodes_dir(), ec)) {
    const std::string name = e.path().filename().string();
    const bool node_file =
        name.size() > 4 && name.compare(name.size() - 4, 4, kNodeFileSuffix) == 0;
    if (node_file && !current.count(name) && fs::remove(e.path(), ec)) ++summary.removed;
  }
  WriteGray();
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return summary;
}

NodeFilesSummary BuildNodeFiles(const std::string& store_dir, const std::vector<MergeMode>& modes) {
  TileServerOptions options;
  options.node_cache_bytes = 1 << 20;  // nothing is served from this one
  return TileServer(store_dir, options).WriteNodeFiles(modes);
}

std::shared_ptr<const EncodedNode> TileServer::Node(const std::string& key, MergeMode mode) {
  const LodNode* n = lod_->Find(key);
  if (!n) throw NotFound("no LOD node '" + key + "' in this session's tile store");
  const auto v = CurrentVersions();
  const std::string version = VersionOf(*n, *v);
  const std::string cache_key = key + "|" + MergeModeName(mode) + "|" + version;
  if (auto hit = nodes_.Find(cache_key)) return hit;
  // Encoded outside the lock: concurrent misses of one node may both encode.
  std::shared_ptr<const EncodedNode> node;
  if (IsCoarse(*n)) {
    std::string body = ReadNodeFile(NodeFilePath(key, mode, version), n->num_points);
    if (!body.empty()) {
      auto e = std::make_shared<EncodedNode>();
      e->key = key;
      e->version = version;
      e->etag = Etag(version, mode);
      e->points = n->num_points;
      e->body = std::move(body);
      e->from_file = true;
      Finalize(e.get());
      node = e;
      ++node_file_hits_;
    } else {
      node = Encode(*n, mode, *v);
      WriteNodeFile(key, mode, *node);
    }
  } else {
    node = Encode(*n, mode, *v);
  }
  const size_t bytes = node->bytes();
  return nodes_.Insert(cache_key, std::move(node), bytes);
}

TileServer::Stats TileServer::stats() const {
  const LruCacheStats c = nodes_.stats();
  Stats s;
  s.hits = c.hits;
  s.misses = c.misses;
  s.evictions = c.evictions;
  s.bytes = c.bytes;
  s.entries = c.entries;
  return s;
}

}  // namespace limner::storage
