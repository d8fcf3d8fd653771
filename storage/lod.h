// Level-of-detail octree built at ingest, Potree 2.0 style: a cube over the
// map, root spacing = cube / 128 halving per level, nodes keyed "D-X-Y-Z"
// (EPT keys; children of D-X-Y-Z are D+1-2X+{0,1}-...). Each node holds at
// most one point per cell of its 128^3 sampling grid; a point goes to the
// shallowest node whose cell is still free, the deepest level takes the rest.
//
// Nodes hold references (tile id, index in tile) rather than copies, so a
// color or attribute stored per tile point reaches every level at once and
// the hierarchy never needs a rebuild when colors change.
//
// The tile grid is aligned with the octree: a tile is exactly one node at
// depth tile_depth, so levels >= tile_depth are built tile by tile with
// bounded memory, and only the coarse levels above share state.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace limner::storage {

class Database;
struct TileData;

struct LodOptions {
  int grid = 128;                       // sampling cells per node edge (Potree: 128)
  uint32_t target_node_points = 10000;  // sizes the depth below a tile
  int max_depth_below_tile = 6;
  void Validate() const;
};

struct PointRef {
  uint32_t tile = 0;
  uint32_t index = 0;
};

struct LodNode {
  int depth = 0;
  int32_t x = 0, y = 0, z = 0;
  uint32_t num_points = 0;
  uint64_t byte_offset = 0;  // into lod/refs.bin, PointRef records
  std::string Key() const;   // "D-X-Y-Z"
};

// The node a "D-X-Y-Z" key names, in the one spelling LodNode::Key writes
// (decimal, no leading zeros or signs but '-' of a negative coordinate,
// within int32): "00-0-0-0", "0-0-0-0-7" or "4294967296-0-0-0" are no
// node's keys, so a node is never found, or its file written, under a
// second name. Only depth, x, y, z are set.
std::optional<LodNode> ParseNodeKey(const std::string& key);

struct LodGeometry {
  Eigen::Vector3d cube_origin = Eigen::Vector3d::Zero();
  double cube_size = 0;
  int tile_depth = 0;
  int grid = 128;
  double Spacing(int depth) const { return cube_size / grid / double(int64_t{1} << depth); }
  double NodeSize(int depth) const { return cube_size / double(int64_t{1} << depth); }
};

// Read side: the node table from the catalog, references from lod/refs.bin.
class LodHierarchy {
 public:
  explicit LodHierarchy(const std::string& store_dir);
  const LodGeometry& geometry() const { return geometry_; }
  const std::vector<LodNode>& nodes() const { return nodes_; }  // sorted by depth, then key
  const LodNode* Find(const std::string& key) const;
  std::vector<PointRef> ReadNode(const LodNode& node) const;

 private:
  std::string dir_;
  LodGeometry geometry_;
  std::vector<LodNode> nodes_;
};

// Write side, used by ingest. AddTile is thread-safe.
class LodBuilder {
 public:
  LodBuilder(const std::string& store_dir, const LodGeometry& geometry, const LodOptions& options);
  ~LodBuilder();
  void AddTile(const TileData& tile);
  // Appends the coarse nodes, fsyncs lod/refs.bin and returns all nodes; the
  // caller records them in the catalog inside its commit transaction.
  std::vector<LodNode> Finish();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

void WriteLodNodes(Database& db, const LodGeometry& geometry, const std::vector<LodNode>& nodes);

}  // namespace limner::storage
