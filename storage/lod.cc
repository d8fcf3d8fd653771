#include "storage/lod.h"

#include <fcntl.h>
#include <openvdb/openvdb.h>
#include <unistd.h>

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <map>
#include <mutex>
#include <tuple>

#include "engine/core/check.h"
#include "storage/sqlite_db.h"
#include "storage/store_layout.h"
#include "storage/tile_catalog.h"
#include "storage/tile_store.h"
#include "storage/vdb_init.h"

namespace limner::storage {
namespace {

using NodeKey = std::tuple<int, int32_t, int32_t, int32_t>;  // depth, x, y, z

std::string RefsPath(const std::string& dir) { return StoreLayout(dir).lod_refs(); }

std::string Fmt(double v) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%.17g", v);
  return buf;
}

}  // namespace

void LodOptions::Validate() const {
  LIMNER_CHECK(grid >= 2 && grid <= 1024 && (grid & (grid - 1)) == 0,
               "lod grid must be a power of two in [2, 1024], got " << grid);
  LIMNER_CHECK(target_node_points >= 1, "lod target_node_points must be >= 1");
  LIMNER_CHECK(max_depth_below_tile >= 0 && max_depth_below_tile <= 10,
               "lod max_depth_below_tile must be in [0, 10]");
}

std::string LodNode::Key() const {
  return std::to_string(depth) + "-" + std::to_string(x) + "-" + std::to_string(y) + "-" +
         std::to_string(z);
}

std::optional<LodNode> ParseNodeKey(const std::string& key) {
  if (key.size() > 64) return std::nullopt;
  int32_t v[4];
  const char* p = key.data();
  const char* end = key.data() + key.size();
  for (int i = 0; i < 4; ++i) {
    if (i > 0) {
      if (p == end || *p != '-') return std::nullopt;
      ++p;
    }
    const auto [next, ec] = std::from_chars(p, end, v[i]);
    if (ec != std::errc() || next == p) return std::nullopt;
    p = next;
  }
  if (p != end || v[0] < 0) return std::nullopt;
  LodNode n;
  n.depth = v[0];
  n.x = v[1];
  n.y = v[2];
  n.z = v[3];
  if (n.Key() != key) return std::nullopt;  // "00", "-0", "+1": not the canonical spelling
  return n;
}

struct LodBuilder::Impl {
  std::string dir;
  LodGeometry g;
  LodOptions options;
  int fd = -1;
  uint64_t offset = 0;
  std::mutex write_mutex;  // refs file + nodes
  std::vector<LodNode> nodes;
  // Coarse levels (above the tile depth) span tiles: their occupancy is
  // shared. Sparse VDB masks keep it small (one bit per occupied cell).
  std::mutex coarse_mutex;
  std::vector<openvdb::MaskGrid::Ptr> coarse;
  std::map<NodeKey, std::vector<PointRef>> coarse_nodes;

  void Append(const NodeKey& key, const std::vector<PointRef>& refs) {
    std::lock_guard<std::mutex> lock(write_mutex);
    const char* p = reinterpret_cast<const char*>(refs.data());
    size_t bytes = refs.size() * sizeof(PointRef);
    while (bytes > 0) {
      const ssize_t w = ::write(fd, p, bytes);
      LIMNER_CHECK(w > 0, RefsPath(dir) << ": write failed: " << std::strerror(errno));
      p += w;
      bytes -= static_cast<size_t>(w);
    }
    LodNode n;
    std::tie(n.depth, n.x, n.y, n.z) = key;
    n.num_points = static_cast<uint32_t>(refs.size());
    n.byte_offset = offset;
    offset += refs.size() * sizeof(PointRef);
    nodes.push_back(n);
  }
};

LodBuilder::LodBuilder(const std::string& dir, const LodGeometry& g, const LodOptions& options)
    : impl_(std::make_unique<Impl>()) {
  options.Validate();
  EnsureOpenVdbInitialized();
  impl_->dir = dir;
  impl_->g = g;
  impl_->options = options;
  impl_->fd = ::open(RefsPath(dir).c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  LIMNER_CHECK(impl_->fd >= 0, RefsPath(dir) << ": cannot create: " << std::strerror(errno));
  for (int d = 0; d < g.tile_depth; ++d) impl_->coarse.push_back(openvdb::MaskGrid::create());
}

LodBuilder::~LodBuilder() {
  if (impl_->fd >= 0) ::close(impl_->fd);
}

namespace {

// Spreads the low 21 bits of v to every third bit (Morton interleave).
uint64_t Spread3(uint64_t v) {
  v &= 0x1FFFFF;
  v = (v | v << 32) & 0x1F00000000FFFFull;
  v = (v | v << 16) & 0x1F0000FF0000FFull;
  v = (v | v << 8) & 0x100F00F00F00F00Full;
  v = (v | v << 4) & 0x10C30C30C30C30C3ull;
  v = (v | v << 2) & 0x1249249249249249ull;
  return v;
}

uint32_t Priority(uint32_t source_index) {  // splitmix-style hash
  uint64_t z = source_index + 0x9E3779B97F4A7C15ull;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return static_cast<uint32_t>(z ^ (z >> 31));
}

struct Item {
  uint64_t key;  // Morton code of the deepest-level cell within the tile
  uint32_t index;
  uint32_t priority;
};

// LSD radix sort on the low `bits` of key, 11 bits per pass.
void RadixSort(std::vector<Item>* items, int bits) {
  std::vector<Item> tmp(items->size());
  for (int shift = 0; shift < bits; shift += 11) {
    size_t count[2049] = {0};
    for (const Item& it : *items) ++count[((it.key >> shift) & 2047) + 1];
    for (int k = 0; k < 2048; ++k) count[k + 1] += count[k];
    for (const Item& it : *items) tmp[count[(it.key >> shift) & 2047]++] = it;
    items->swap(tmp);
  }
}

}  // namespace

void LodBuilder::AddTile(const TileData& tile) {
  Impl& m = *impl_;
  const LodGeometry& g = m.g;
  const size_t n = tile.size();
  if (n == 0) return;
  const int T = g.tile_depth;
  int grid_bits = 0;
  while ((1 << grid_bits) < g.grid) ++grid_bits;
  // Levels below the tile: deep enough that the deepest nodes hold about
  // target_node_points on a surface (4 children share a parent's points),
  // and shallow enough that in-tile cell coordinates fit in 21 bits.
  int below = 0;
  while (below < m.options.max_depth_below_tile && grid_bits + below < 21 &&
         double(n) / std::pow(4.0, below) > m.options.target_node_points)
    ++below;
  const int deepest = T + below;
  const int local_bits = grid_bits + below;  // per axis, deepest cells within the tile
  // The tile is node (T, tx, ty, tz); its deepest cells are numbered from
  // its corner, so coarser cells and nodes are prefixes of the Morton code.
  const Eigen::Vector3d corner = tile.origin - g.cube_origin;
  const double tile_size = g.NodeSize(T);
  const int64_t tx = std::llround(corner.x() / tile_size),
                ty = std::llround(corner.y() / tile_size),
                tz = std::llround(corner.z() / tile_size);
  const double inv = 1.0 / g.Spacing(deepest);
  const int64_t cells = int64_t{1} << local_bits;
  std::vector<Item> items(n);
  for (size_t i = 0; i < n; ++i) {
    // Float rounding can put a point a hair outside its tile: clamp, so its
    // deep nodes stay inside and no two tiles emit the same node key.
    int64_t c[3];
    for (int a = 0; a < 3; ++a)
      c[a] = std::clamp<int64_t>(static_cast<int64_t>(std::floor(tile.positions[i][a] * inv)), 0,
                                 cells - 1);
    items[i] = Item{Spread3(c[0]) << 2 | Spread3(c[1]) << 1 | Spread3(c[2]),
                    static_cast<uint32_t>(i), Priority(tile.source_index[i])};
  }
  // Sorted by cell, every level's cells (and nodes) are runs of the array:
  // sampling becomes a few sequential passes instead of a hash probe per
  // point and level, which missed the cache on every deep lookup.
  RadixSort(&items, 3 * local_bits);
  std::vector<uint8_t> taken(n, 0);

  auto decode = [](uint64_t key, int axis) {
    uint64_t v = 0;
    for (int b = 0; b < 21; ++b) v |= ((key >> (3 * b + 2 - axis)) & 1) << b;
    return static_cast<int64_t>(v);
  };
  struct NodeCursor {
    std::map<NodeKey, std::vector<PointRef>>* nodes;
    NodeKey key{-1, 0, 0, 0};
    std::vector<PointRef>* refs = nullptr;
    void Add(const NodeKey& k, PointRef r) {
      if (!refs || k != key) {
        key = k;
        refs = &(*nodes)[k];
      }
      refs->push_back(r);
    }
  };
  // Node of a deepest-level cell key at depth d.
  auto node_of = [&](uint64_t key, int d) {
    if (d >= T) {
      const int sh = 3 * (deepest - d + grid_bits);
      const uint64_t local = key >> sh;  // node within the tile's subtree
      const int k = d - T;
      return NodeKey{d, static_cast<int32_t>((tx << k) + decode(local, 0)),
                     static_cast<int32_t>((ty << k) + decode(local, 1)),
                     static_cast<int32_t>((tz << k) + decode(local, 2))};
    }
    const int up = T - d;
    return NodeKey{d, static_cast<int32_t>(tx >> up), static_cast<int32_t>(ty >> up),
                   static_cast<int32_t>(tz >> up)};
  };

  // Coarse levels: one candidate per coarse cell of this tile (the lowest
  // priority hash, so the choice does not depend on file order), checked
  // against the cells other tiles already filled.
  for (int d = 0; d < T; ++d) {
    const int sh = 3 * (deepest - d);  // a level-d cell is a run of this many key bits
    std::vector<std::pair<openvdb::Coord, size_t>> candidates;
    for (size_t b = 0; b < n;) {
      const uint64_t prefix = sh >= 64 ? 0 : items[b].key >> sh;
      size_t best = n;
      size_t e = b;
      for (; e < n && (sh >= 64 ? 0 : items[e].key >> sh) == prefix; ++e)
        if (!taken[e] && (best == n || items[e].priority < items[best].priority)) best = e;
      if (best < n) {
        const double cell = g.Spacing(d);
        const Eigen::Vector3d p = corner + tile.positions[items[best].index].cast<double>();
        candidates.emplace_back(openvdb::Coord(static_cast<int32_t>(std::floor(p.x() / cell)),
                                               static_cast<int32_t>(std::floor(p.y() / cell)),
                                               static_cast<int32_t>(std::floor(p.z() / cell))),
                                best);
      }
      b = e;
    }
    std::lock_guard<std::mutex> lock(m.coarse_mutex);
    auto acc = m.coarse[d]->getAccessor();
    NodeCursor cursor{&m.coarse_nodes};
    for (const auto& [c, k] : candidates) {
      if (acc.isValueOn(c)) continue;
      acc.setValueOn(c);
      taken[k] = 1;
      cursor.Add(node_of(items[k].key, d), PointRef{tile.id, items[k].index});
    }
  }
  // Levels inside the tile: the lowest-priority free point of each cell.
  std::map<NodeKey, std::vector<PointRef>> local;
  NodeCursor cursor{&local};
  // Sorted points change node rarely: decode the node key only then.
  uint64_t memo_prefix = ~uint64_t{0};
  int memo_depth = -1;
  NodeKey memo_key;
  auto local_node = [&](uint64_t key, int d) {
    const uint64_t prefix = key >> (3 * (deepest - d + grid_bits));
    if (prefix != memo_prefix || d != memo_depth) {
      memo_prefix = prefix;
      memo_depth = d;
      memo_key = node_of(key, d);
    }
    return memo_key;
  };
  for (int d = T; d < deepest; ++d) {
    const int sh = 3 * (deepest - d);
    for (size_t b = 0; b < n;) {
      const uint64_t prefix = items[b].key >> sh;
      size_t best = n;
      size_t e = b;
      for (; e < n && (items[e].key >> sh) == prefix; ++e)
        if (!taken[e] && (best == n || items[e].priority < items[best].priority)) best = e;
      if (best < n) {
        taken[best] = 1;
        cursor.Add(local_node(items[best].key, d), PointRef{tile.id, items[best].index});
      }
      b = e;
    }
  }
  // The deepest level keeps every remaining point.
  for (size_t k = 0; k < n; ++k)
    if (!taken[k]) cursor.Add(local_node(items[k].key, deepest), PointRef{tile.id, items[k].index});
  for (const auto& [key, refs] : local) m.Append(key, refs);
}

std::vector<LodNode> LodBuilder::Finish() {
  Impl& m = *impl_;
  for (const auto& [key, refs] : m.coarse_nodes) m.Append(key, refs);
  m.coarse_nodes.clear();
  LIMNER_CHECK(::fsync(m.fd) == 0, RefsPath(m.dir) << ": fsync failed");
  LIMNER_CHECK(::close(m.fd) == 0, RefsPath(m.dir) << ": close failed");
  m.fd = -1;
  std::vector<LodNode> nodes = std::move(m.nodes);
  std::sort(nodes.begin(), nodes.end(), [](const LodNode& a, const LodNode& b) {
    return std::tie(a.depth, a.x, a.y, a.z) < std::tie(b.depth, b.x, b.y, b.z);
  });
  return nodes;
}

void WriteLodNodes(Database& db, const LodGeometry& g, const std::vector<LodNode>& nodes) {
  Statement ins(db,
                "INSERT INTO lod_nodes (key, depth, x, y, z, num_points, byte_offset)"
                " VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)");
  for (const LodNode& n : nodes) {
    ins.Bind(1, n.Key())
        .Bind(2, int64_t{n.depth})
        .Bind(3, int64_t{n.x})
        .Bind(4, int64_t{n.y})
        .Bind(5, int64_t{n.z})
        .Bind(6, int64_t{n.num_points})
        .Bind(7, static_cast<int64_t>(n.byte_offset));
    ins.Run();
  }
  SetMeta(db, "lod_origin_x", Fmt(g.cube_origin.x()));
  SetMeta(db, "lod_origin_y", Fmt(g.cube_origin.y()));
  SetMeta(db, "lod_origin_z", Fmt(g.cube_origin.z()));
  SetMeta(db, "lod_cube_size", Fmt(g.cube_size));
  SetMeta(db, "lod_tile_depth", std::to_string(g.tile_depth));
  SetMeta(db, "lod_grid", std::to_string(g.grid));
}

LodHierarchy::LodHierarchy(const std::string& dir) : dir_(dir) {
  const StoreStatus status = InspectStore(dir);
  LIMNER_CHECK(status.complete, dir << ": no completely ingested map here");
  auto db = OpenTileCatalog(dir);
  LIMNER_CHECK(GetMeta(*db, "lod") == "1", dir << ": the store was ingested without LOD");
  geometry_.cube_origin = {std::stod(GetMeta(*db, "lod_origin_x")),
                           std::stod(GetMeta(*db, "lod_origin_y")),
                           std::stod(GetMeta(*db, "lod_origin_z"))};
  geometry_.cube_size = std::stod(GetMeta(*db, "lod_cube_size"));
  geometry_.tile_depth = std::stoi(GetMeta(*db, "lod_tile_depth"));
  geometry_.grid = std::stoi(GetMeta(*db, "lod_grid"));
  Statement s(*db,
              "SELECT depth, x, y, z, num_points, byte_offset FROM lod_nodes"
              " ORDER BY depth, x, y, z");
  while (s.Step()) {
    LodNode n;
    n.depth = static_cast<int>(s.ColumnInt(0));
    n.x = static_cast<int32_t>(s.ColumnInt(1));
    n.y = static_cast<int32_t>(s.ColumnInt(2));
    n.z = static_cast<int32_t>(s.ColumnInt(3));
    n.num_points = static_cast<uint32_t>(s.ColumnInt(4));
    n.byte_offset = static_cast<uint64_t>(s.ColumnInt(5));
    nodes_.push_back(n);
  }
  s.Reset();
}

const LodNode* LodHierarchy::Find(const std::string& key) const {
  const std::optional<LodNode> k = ParseNodeKey(key);
  if (!k) return nullptr;
  const int d = k->depth;
  const int32_t x = k->x, y = k->y, z = k->z;
  const auto it =
      std::lower_bound(nodes_.begin(), nodes_.end(), std::make_tuple(d, x, y, z),
                       [](const LodNode& n, const std::tuple<int, int32_t, int32_t, int32_t>& k) {
                         return std::tie(n.depth, n.x, n.y, n.z) < k;
                       });
  if (it == nodes_.end() || std::tie(it->depth, it->x, it->y, it->z) != std::tie(d, x, y, z))
    return nullptr;
  return &*it;
}

std::vector<PointRef> LodHierarchy::ReadNode(const LodNode& node) const {
  const std::string path = RefsPath(dir_);
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  LIMNER_CHECK(fd >= 0, path << ": cannot open: " << std::strerror(errno));
  std::vector<PointRef> refs(node.num_points);
  const size_t bytes = refs.size() * sizeof(PointRef);
  const ssize_t r = ::pread(fd, refs.data(), bytes, static_cast<off_t>(node.byte_offset));
  ::close(fd);
  LIMNER_CHECK(r == static_cast<ssize_t>(bytes), path << ": short read of node " << node.Key());
  return refs;
}

}  // namespace limner::storage
