// In-memory point clouds as the engine sees them: world-frame double
// positions plus the optional per-point attributes LiDAR maps carry.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <vector>

namespace limner {

struct PointCloud {
  std::vector<Eigen::Vector3d> positions;
  std::vector<float> intensity;   // empty when the file has none
  std::vector<double> timestamp;  // empty when the file has none

  size_t size() const { return positions.size(); }
  bool has_intensity() const { return !intensity.empty(); }
  void reserve(size_t n, bool with_intensity, bool with_timestamp) {
    positions.reserve(n);
    if (with_intensity) intensity.reserve(n);
    if (with_timestamp) timestamp.reserve(n);
  }
};

using Rgb = std::array<uint8_t, 3>;

// The SPEC's colored.ply: one row per input point (any order).
struct ColoredCloud {
  std::vector<Eigen::Vector3d> positions;
  std::vector<Rgb> rgb;
  std::vector<uint32_t> source_index;
  std::vector<int32_t> image_id;  // -1 = not colored
  std::vector<float> score;
  size_t size() const { return positions.size(); }
};

}  // namespace limner
