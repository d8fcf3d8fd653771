// What viewers fetch from a tile store (tile_store.h): the LOD hierarchy as
// JSON and each LOD node as a compact binary blob with its points' colors in
// one merge mode. Encoded nodes are cached in a byte-bounded LRU; every node
// carries a version derived from the colors files of the tiles it covers, so
// a viewer refetches exactly the nodes whose colors changed while the
// session is processing (ETag / If-None-Match, or ?v= in the URL).
//
// Node binary format (little endian), kNodeFormatVersion 1:
//   0   char[4]  magic "LMN1"
//   4   u32      num_points n
//   8   u32      flags: bit 0 = some point is colored
//   12  u32      header bytes (64)
//   16  f64[3]   origin: the node cube's minimum corner, world frame
//   40  f64      scale: world position = origin + q * scale (q below)
//   48  u32      colored points
//   52  u32[3]   reserved (0)
//   64  u16[3n]  q: quantized positions relative to origin (x y z per point)
//       u8[3n]   rgb (uncolored points: intensity gray)
//       u16[n]   image id (index into the session's image list; 0xFFFF = none)
//       u8[n]    score * 255, rounded (0 for uncolored points)
//       u32[n]   source_index
// Each array starts at a multiple of 4 bytes (zero padding), so a browser
// can view it as a typed array without copying.
//
// Coarse nodes (depth <= tile depth) span many tiles or sample a whole one:
// the root of a 100 M point map references points in every tile, far too
// many reads for a first frame. BuildNodeFiles (run after every merge) encodes them all in one pass
// over the tiles into DIR/nodes/<key>.<mode>.<version>.lmn; a server serves
// a coarse node from its file when one exists for the current version, and
// otherwise encodes it and writes the file. The version in the name is the
// one computed before the colors were read, so a file never holds colors
// older than its name says.
//
// Hierarchy chunks (HierarchyChunk): hierarchy.json lists every node (3.6 MB
// for a 100 M point map), which a first frame cannot wait for. A chunk holds
// the nodes of kChunkLevels + 1 levels below a chunk root (a node whose depth
// is a multiple of kChunkLevels), as Potree 2.0's hierarchy.bin does; nodes
// of its last level that have children are proxies, whose children come in
// the chunk rooted at them. A viewer starts from chunk 0-0-0-0 and fetches a
// proxy's chunk only when it wants to refine that node.
// Chunk format (little endian), kChunkFormatVersion 1:
//   0   char[4]  magic "LMH1"
//   4   u32      records n
//   8   u32      record bytes (40)
//   12  u32      header bytes (88)
//   16  f64[3]   cube_origin (world frame)
//   40  f64      cube_size; root spacing = cube_size / grid
//   48  u32      grid
//   52  u32      levels per chunk (kChunkLevels)
//   56  u64      identity of the ingest (TileServer::identity(), as a number)
//   64  u64      points of the whole map
//   72  u32      nodes of the whole map
//   76  u32      tiles
//   80  u32      colored tiles
//   84  u32      reserved (0)
//   88  records, breadth first from the chunk root, each node's children in
//       increasing octant order (octant = (x & 1) << 2 | (y & 1) << 1 | (z & 1),
//       Potree's), so keys follow from the root's key and the child masks:
//   +0  u8       type: 0 inner (children in this chunk), 1 leaf, 2 proxy
//   +1  u8       child mask (bit = octant)
//   +2  u16      reserved (0)
//   +4  u32      points
//   +8  u64      version (hex of it = the node's version in hierarchy.json)
//   +16 f32[6]   tight bounds relative to cube_origin: min xyz, max xyz
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <unordered_map>
#include <vector>

#include "engine/color/merge.h"
#include "engine/core/lru_cache.h"

namespace limner::storage {

class TileStore;
class TileCache;
class CandidateStore;
class LodHierarchy;
struct LodNode;

constexpr int kNodeFormatVersion = 1;
constexpr uint16_t kNoImage = 0xFFFF;
constexpr int kChunkFormatVersion = 1;
constexpr int kChunkLevels = 4;
constexpr uint32_t kChunkHeaderBytes = 88;
constexpr uint32_t kChunkRecordBytes = 40;
constexpr uint32_t kPotreeRecordBytes = 22;
constexpr uint32_t kPotreeBytesPerPoint = 18;  // int32 x 3 + uint16 x 3
constexpr double kPotreeScale = 0.001;

struct TileServerOptions {
  size_t node_cache_bytes = 64u << 20;   // encoded nodes
  size_t tile_cache_bytes = 128u << 20;  // decoded tiles and their colors
  // Optional: returns a compressed copy (gzip); kept with the node when it
  // is at most 90 % of the raw size. Injected so storage needs no zlib.
  std::function<std::string(const std::string&)> compress;
};

struct EncodedNode {
  std::string key;
  std::string version;  // hex; changes when a covered tile's colors change
  std::string etag;     // quoted, strong; differs per mode
  std::string body;     // the format above
  std::string gzip;     // empty when compression does not pay
  uint32_t points = 0;
  bool from_file = false;  // read from a node file (BuildNodeFiles), not encoded from tiles
  size_t bytes() const { return body.size() + gzip.size() + key.size() + 128; }
};

struct NodeFilesSummary {
  size_t nodes = 0;    // coarse nodes
  size_t files = 0;    // written now (nodes x modes, minus those already current)
  size_t removed = 0;  // files of older versions
  uint64_t points = 0;
  uint64_t bytes = 0;  // of the files written
  double seconds = 0;
};

// Writes the node files of every coarse node of the store in DIR in each
// mode, reading each tile once, and removes files of older versions. Safe
// while a daemon serves the store (files are renamed into place). Memory:
// the coarse nodes' encodings (16 B per point per mode) plus the tile cache.
NodeFilesSummary BuildNodeFiles(const std::string& store_dir,
                                const std::vector<MergeMode>& modes = {
                                    MergeMode::kReliability, MergeMode::kFirst, MergeMode::kMean});

// Thread-safe: many HTTP threads call Hierarchy and Node at once.
class TileServer {
 public:
  // Throws limner::Error when dir holds no completely ingested store with LOD.
  explicit TileServer(const std::string& dir, TileServerOptions options = {});
  ~TileServer();
  TileServer(const TileServer&) = delete;
  TileServer& operator=(const TileServer&) = delete;

  // Identity of the ingest behind this server (lod/refs.bin's inode, size,
  // mtime): a re-ingested store gets a new one and needs a new server.
  static std::string StoreIdentity(const std::string& dir);
  const std::string& identity() const { return identity_; }

  // {"format", "geometry": {cube_origin, cube_size, spacing, grid,
  // tile_depth}, "points", "colored_tiles", "modes", "nodes": [{key, points,
  // bounds, children, version}]} with the current versions.
  std::string HierarchyJson();
  // The chunk rooted at `key` (format above) with the current versions;
  // cached per versions snapshot. Throws NotFound when no node has the key
  // or its depth is not a multiple of kChunkLevels.
  std::shared_ptr<const std::string> HierarchyChunk(const std::string& key);
  // The session in the Potree 2.0 layout (metadata.json, hierarchy.bin,
  // octree.bin) so existing Potree viewers can open it. hierarchy.bin uses
  // the chunks above (kChunkLevels levels, proxies) as Potree's 22-byte
  // records (type u8, childMask u8, numPoints u32, byteOffset u64, byteSize
  // u64); octree.bin is the nodes in table order, each point int32 x y z
  // (world = offset + v * kPotreeScale, offset = cube_origin) then rgb u16
  // x 3, interleaved. Fixed per ingest, so computed once; node bytes come
  // from Node() in one merge mode (PotreeNode).
  struct PotreeLayout {
    std::string metadata;           // metadata.json
    std::string hierarchy;          // hierarchy.bin
    std::vector<uint64_t> offsets;  // octree.bin offset of node i; back() = size
  };
  const PotreeLayout& Potree();
  // octree.bin bytes of node `index` (in lod nodes() order).
  std::string PotreeNode(size_t index, MergeMode mode);

  // The node's current version (the same in every mode: it changes with
  // the colors of the tiles the node covers), or "" when no node has the key.
  std::string NodeVersion(const std::string& key);
  // The strong ETag of a node version in one mode.
  static std::string Etag(const std::string& version, MergeMode mode);
  // Throws NotFound when the key names no node.
  std::shared_ptr<const EncodedNode> Node(const std::string& key, MergeMode mode);

  struct Stats {
    uint64_t hits = 0, misses = 0, evictions = 0;
    size_t bytes = 0, entries = 0;
  };
  Stats stats() const;

  // See BuildNodeFiles.
  NodeFilesSummary WriteNodeFiles(const std::vector<MergeMode>& modes);
  // Coarse nodes served from node files since this server opened.
  uint64_t node_file_hits() const { return node_file_hits_.load(); }

 private:
  struct Versions;      // colors versions per tile and coarse node
  struct TileColors;    // one tile's colors in one mode, ready to copy
  struct TileGeometry;  // fixed per ingest: tile of each node, tight bounds
  struct Tree;          // fixed per ingest: children in octant order, tight bounds
  const Tree& tree();
  std::vector<uint32_t> ChunkOrder(uint32_t root_index);  // breadth first
  std::once_flag potree_once_;
  std::unique_ptr<PotreeLayout> potree_;
  std::shared_ptr<const Versions> CurrentVersions();
  std::shared_ptr<const EncodedNode> Encode(const LodNode& node, MergeMode mode,
                                            const Versions& versions);
  std::shared_ptr<const TileColors> Colors(uint32_t tile, MergeMode mode, uint64_t version);
  std::string VersionOf(const LodNode& node, const Versions& v) const;
  std::string NodeFilePath(const std::string& key, MergeMode mode,
                           const std::string& version) const;
  // The node file's body when it exists and is well formed, else "".
  std::string ReadNodeFile(const std::string& path, uint32_t points) const;
  void WriteNodeFile(const std::string& key, MergeMode mode, const EncodedNode& node);
  void Finalize(EncodedNode* node) const;  // gzip when it pays
  bool IsCoarse(const LodNode& node) const;
  // nodes/gray.txt: the gray range of this ingest, for the next server.
  void WriteGray() const;

  std::string dir_;
  TileServerOptions options_;
  std::string identity_;
  std::unique_ptr<TileStore> store_;
  std::unique_ptr<TileCache> tiles_;
  std::unique_ptr<CandidateStore> candidates_;
  std::unique_ptr<LodHierarchy> lod_;
  float gray_lo_ = 0, gray_hi_ = 1;  // intensity range mapped to gray
  bool gray_known_ = false;          // read from nodes/gray.txt
  std::atomic<uint64_t> node_file_hits_{0};
  std::mutex files_mutex_;
  std::unordered_map<std::string, std::string> written_;  // key|mode -> last file written

  std::mutex versions_mutex_;
  std::shared_ptr<const Versions> versions_;
  int64_t gate_colors_ns_ = -1, gate_candidates_ns_ = -1;
  bool gate_stable_ = false;
  int64_t last_scan_ns_ = 0;
  std::unique_ptr<TileGeometry> geo_;
  std::once_flag tree_once_;
  std::unique_ptr<Tree> tree_;

  // Keyed by node|mode|version and tile|mode|version: an entry of an old
  // version is never served and ages out.
  LruCache<std::string, EncodedNode> nodes_;
  LruCache<std::string, TileColors> colors_;
};

}  // namespace limner::storage
