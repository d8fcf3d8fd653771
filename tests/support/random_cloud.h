// A random block of points at UTM-sized coordinates (70 x 30 x 5 m), with
// intensity: the map the tile-server tests ingest. At these coordinates a
// float32 world position would be off by 0.25 m, so the tests also check
// that tile-relative storage keeps the precision.
#pragma once

#include <random>

#include "engine/core/point_cloud.h"

namespace limner::testing {

inline PointCloud RandomUtmBlock(int points, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  PointCloud cloud;
  for (int i = 0; i < points; ++i) {
    cloud.positions.emplace_back(512345.25 + 70 * u(rng), 4.1e6 + 30 * u(rng), 80 + 5 * u(rng));
    cloud.intensity.push_back(static_cast<float>(255 * u(rng)));
  }
  return cloud;
}

}  // namespace limner::testing
