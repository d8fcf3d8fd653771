#include "storage/store_nearest.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>
#include <vector>

#include "engine/core/check.h"
#include "storage/tile_cache.h"
#include "storage/tile_store.h"

namespace limner::storage {

NearestPoint FindNearestPoint(const TileStore& store, TileCache* cache,
                              const Eigen::Vector3d& query) {
  LIMNER_CHECK(query.allFinite(), "nearest: the query position is not finite");
  std::vector<std::pair<double, uint32_t>> order;  // squared box distance, tile id
  order.reserve(store.tiles().size());
  for (const TileInfo& t : store.tiles())
    if (t.point_count > 0) order.emplace_back(t.bounds.squaredExteriorDistance(query), t.id);
  LIMNER_CHECK(!order.empty(), store.dir() << ": the store holds no points");
  std::sort(order.begin(), order.end());

  NearestPoint best;
  double best_d2 = std::numeric_limits<double>::infinity();
  for (const auto& [box_d2, id] : order) {
    if (box_d2 > best_d2) break;  // every later tile is farther still
    const auto tile = cache->Get(id);
    ++best.tiles_read;
    // Relative coordinates keep the float arithmetic exact enough at UTM scale.
    const Eigen::Vector3f q = (query - tile->origin).cast<float>();
    size_t best_i = tile->size();
    float tile_best = std::numeric_limits<float>::infinity();
    for (size_t i = 0; i < tile->size(); ++i) {
      const float d2 = (tile->positions[i] - q).squaredNorm();
      if (d2 < tile_best) tile_best = d2, best_i = i;
    }
    if (best_i == tile->size()) continue;
    const Eigen::Vector3d p = tile->World(best_i);
    const double d2 = (p - query).squaredNorm();
    if (d2 < best_d2) {
      best_d2 = d2;
      best.source_index = tile->source_index[best_i];
      best.position = p;
    }
  }
  best.distance = std::sqrt(best_d2);
  return best;
}

}  // namespace limner::storage
