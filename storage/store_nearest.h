// The nearest stored point to a query position, found tile by tile: tiles in
// order of their bounds' distance to the query, stopping once the next tile
// cannot hold anything nearer. Reads only the tiles it needs through the
// cache, so it works on maps far larger than memory.
#pragma once

#include <Eigen/Core>
#include <cstdint>

namespace limner::storage {

class TileStore;
class TileCache;

struct NearestPoint {
  uint32_t source_index = 0;
  Eigen::Vector3d position = Eigen::Vector3d::Zero();
  double distance = 0;
  size_t tiles_read = 0;
};

// Throws limner::Error on an empty store.
NearestPoint FindNearestPoint(const TileStore& store, TileCache* cache,
                              const Eigen::Vector3d& query);

}  // namespace limner::storage
