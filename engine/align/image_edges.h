// Image side of the edge alignment: a gray pyramid, Canny edges with
// thresholds taken from each level's gradient-magnitude percentiles, and the
// Euclidean distance transform of the edges per level (distance to the
// nearest edge pixel, in that level's pixels).
#pragma once

#include <vector>

#include "engine/core/image_view.h"

namespace limner {

struct ImageEdgeOptions {
  int levels = 3;                 // level l is downscaled by 2^l
  double high_percentile = 0.90;  // Canny high threshold = this percentile of |grad|
  double low_ratio = 0.45;        // low threshold = low_ratio * high
  double min_high = 60.0;         // floor of the high threshold (Sobel 3x3 units)
  double blur_sigma = 1.0;        // Gaussian blur before the gradients
  void Validate() const;
};

struct DistanceLevel {
  int width = 0, height = 0;
  int scale = 1;          // full-resolution pixels per level pixel
  std::vector<float> dt;  // row-major, width * height, level pixels
  int edge_pixels = 0;

  // Full-resolution pixel -> this level's continuous pixel coordinate.
  float ToLevel(float full) const { return (full + 0.5f) / scale - 0.5f; }
  // Distance in full-resolution pixels at a full-resolution position
  // (nearest level pixel); `outside` when the position leaves the level.
  float DistanceFull(float u, float v, float outside) const {
    const int x = static_cast<int>(ToLevel(u) + 0.5f), y = static_cast<int>(ToLevel(v) + 0.5f);
    if (u < 0 || v < 0 || x >= width || y >= height) return outside;
    return dt[static_cast<size_t>(y) * width + x] * scale;
  }
};

class ImageEdgePyramid {
 public:
  void Build(const ImageView& image, const ImageEdgeOptions& options);
  int num_levels() const { return static_cast<int>(levels_.size()); }
  const DistanceLevel& level(int l) const { return levels_[l]; }

 private:
  std::vector<DistanceLevel> levels_;
};

}  // namespace limner
