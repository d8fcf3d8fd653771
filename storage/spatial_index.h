// The store's spatial index: two sparse OpenVDB grids saved in DIR/index.vdb,
//   "tiles"      Int32Grid over tile keys, value = tile id (background -1)
//   "occupancy"  MaskGrid over world voxels of voxel_size that hold points
// and a frustum query that returns the tiles with an occupied voxel inside a
// camera's view up to a range. The query is conservative: it never misses a
// tile holding a point ExtractScene would keep (tested), and may return a
// tile whose occupied voxels only graze the frustum.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "engine/core/camera.h"
#include "engine/core/rigid3.h"

namespace limner::storage {

class TileStore;
struct TileData;
struct TileInfo;

struct FrustumQuery {
  double min_range_m = 0.0;
  double max_range_m = 60.0;
  double margin_px = 0.0;  // widen the image as SceneOptions::frustum_margin_px does
  void Validate() const;
};

struct FrustumResult {
  std::vector<uint32_t> tiles;  // ascending ids
  size_t tiles_tested = 0;      // tiles whose bounds met the frustum
  size_t voxels_tested = 0;
};

class SpatialIndex {
 public:
  explicit SpatialIndex(const TileStore& store);  // loads DIR/index.vdb
  ~SpatialIndex();
  SpatialIndex(const SpatialIndex&) = delete;
  SpatialIndex& operator=(const SpatialIndex&) = delete;

  double voxel_size() const;
  uint64_t occupied_voxels() const;
  bool IsOccupied(const Eigen::Vector3d& world) const;
  int32_t TileAt(const Eigen::Vector3d& world) const;  // -1 when no tile
  // Thread-safe (each call uses its own accessors).
  FrustumResult QueryFrustum(const Camera& camera, const Rigid3d& world_from_camera,
                             const FrustumQuery& query) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Write side, used by ingest. AddTile is thread-safe.
class SpatialIndexBuilder {
 public:
  SpatialIndexBuilder(double tile_size, double voxel_size);
  ~SpatialIndexBuilder();
  void AddTile(const TileInfo& info, const TileData& tile);
  // Writes path atomically (temporary, fsync, rename).
  void Write(const std::string& path);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace limner::storage
