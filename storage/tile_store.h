// The out-of-core tiled map store: the map is cut into axis-aligned cubic
// tiles on disk, each holding its points relative to the tile's corner as
// float (so UTM-sized coordinates keep sub-mm precision), their intensity and
// their source_index. A SQLite catalog (DIR/tiles.sqlite) lists the tiles;
// DIR/point_tiles.bin maps every source_index to its tile so a single point
// can be found without scanning.
//
// Layout of a store directory:
//   tiles.sqlite         catalog: meta (schema_version, ingest state), tiles, lod_nodes
//   tiles/<id>.tile      one file per tile (format in tile_store.cc)
//   point_tiles.bin      uint32 tile id per source_index
//   index.vdb            OpenVDB occupancy grids (spatial_index.h)
//   lod/refs.bin         LOD node point references (lod.h)
//   normals/<id>.bin     per-tile normals + spacing (tile_normals.h)
//   candidates/, colors/ color candidates and merged colors (candidate_store.h)
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "storage/store_layout.h"

namespace limner::storage {

// Version of the store's on-disk layout and catalog schema.
constexpr int kTileStoreSchemaVersion = 1;

struct TileKey {
  int32_t x = 0, y = 0, z = 0;
  bool operator==(const TileKey& o) const { return x == o.x && y == o.y && z == o.z; }
  bool operator!=(const TileKey& o) const { return !(*this == o); }
};

struct TileInfo {
  uint32_t id = 0;
  TileKey key;
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();  // key * tile_size: positions are relative
  Eigen::AlignedBox3d bounds;                        // world bounds of the tile's points
  uint64_t point_count = 0;
  std::string file;  // relative to the store directory
};

// One tile in memory. source_index is ascending (points keep file order).
struct TileData {
  uint32_t id = 0;
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  std::vector<Eigen::Vector3f> positions;  // relative to origin
  std::vector<float> intensity;            // empty when the map has none
  std::vector<uint32_t> source_index;
  size_t size() const { return positions.size(); }
  size_t bytes() const {
    return sizeof(TileData) + positions.size() * sizeof(Eigen::Vector3f) +
           intensity.size() * sizeof(float) + source_index.size() * sizeof(uint32_t);
  }
  Eigen::Vector3d World(size_t i) const { return origin + positions[i].cast<double>(); }
  // Index of a source_index within the tile, or -1.
  int64_t Find(uint32_t source_index) const;
};

// What a store directory holds, without opening it for reading.
struct StoreStatus {
  bool exists = false;    // a catalog is there
  bool complete = false;  // an ingest finished and committed
  std::string state;      // "empty", "ingesting", "complete"
  std::string source;     // the map the (last) ingest read
  uint64_t points = 0;
};
StoreStatus InspectStore(const std::string& dir);

struct PointLocation {
  uint32_t tile = 0;
  uint32_t index = 0;  // within the tile
};

// Read access to a completely ingested store. Thread-safe for concurrent
// readers (tile reads open their own file handle).
class TileStore {
 public:
  // Throws limner::Error when dir holds no completely ingested store.
  explicit TileStore(const std::string& dir);
  ~TileStore();
  TileStore(const TileStore&) = delete;
  TileStore& operator=(const TileStore&) = delete;

  const std::string& dir() const { return dir_; }
  StoreLayout layout() const { return StoreLayout(dir_); }
  double tile_size() const { return tile_size_; }
  uint64_t point_count() const { return point_count_; }
  bool has_intensity() const { return has_intensity_; }
  const std::vector<TileInfo>& tiles() const { return tiles_; }
  const TileInfo& tile(uint32_t id) const;
  // The tile with this key, or nullptr.
  const TileInfo* FindTile(const TileKey& key) const;
  TileKey KeyOf(const Eigen::Vector3d& world) const;

  // Reads and verifies (checksum, count) one tile file.
  TileData ReadTile(uint32_t id) const;
  // source_index -> tile (point_tiles.bin, memory-mapped) -> index in tile.
  uint32_t TileOf(uint32_t source_index) const;
  // TileOf for many points at once, read from the file in ascending windows
  // instead of through the mapping: bulk lookups leave no map-sized resident
  // pages behind. Thread-safe.
  void TilesOf(const std::vector<uint32_t>& source_indices, std::vector<uint32_t>* tiles) const;
  // The map's bounding box (union of the tiles' bounds).
  Eigen::AlignedBox3d bounds() const;
  PointLocation Locate(uint32_t source_index) const;

 private:
  std::string dir_;
  double tile_size_ = 0;
  uint64_t point_count_ = 0;
  bool has_intensity_ = false;
  std::vector<TileInfo> tiles_;
  std::vector<std::pair<uint64_t, uint32_t>> key_index_;  // packed key -> id, sorted
  const uint32_t* point_tiles_ = nullptr;                 // mmap of point_tiles.bin
  size_t point_tiles_bytes_ = 0;
};

// ---- building blocks shared by ingest and the other store modules ----

uint64_t PackTileKey(const TileKey& key);
std::string TileFileName(uint32_t id);  // "tiles/<id>.tile"

// Writes one tile's file to `path` (not atomic by itself: ingest writes
// temporaries and renames them after one filesystem sync, see ingest.cc).
void WriteTileFile(const std::string& path, const TileData& tile);
TileData ReadTileFile(const std::string& path);

// A fast 64-bit checksum over whole words (tile and candidate files).
uint64_t Checksum64(const void* data, size_t bytes, uint64_t seed = 0);

}  // namespace limner::storage
