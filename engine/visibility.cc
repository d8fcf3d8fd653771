#include "engine/visibility.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "engine/core/check.h"

namespace limner {

void VisibilityOptions::Validate() const {
  LIMNER_CHECK(cell_px >= 1 && cell_px <= 32, "visibility cell_px must be in [1, 32]");
  LIMNER_CHECK(splat_scale >= 0 && std::isfinite(splat_scale), "splat_scale must be >= 0");
  LIMNER_CHECK(max_splat_cells >= 0 && max_splat_cells <= 64, "max_splat_cells must be in [0, 64]");
  LIMNER_CHECK(depth_tolerance_m >= 0 && depth_tolerance_rel >= 0, "depth tolerances must be >= 0");
  LIMNER_CHECK(edge_jump_m > 0 && edge_jump_rel >= 0, "edge jump thresholds must be positive");
  LIMNER_CHECK(edge_dilate_cells >= 0 && edge_dilate_cells <= 16, "edge_dilate_cells in [0, 16]");
  LIMNER_CHECK(border_px >= 0, "border_px must be >= 0");
}

DepthBuffer::DepthBuffer(int width, int height, const VisibilityOptions& options) {
  Reset(width, height, options);
}

void DepthBuffer::Reset(int width, int height, const VisibilityOptions& options) {
  options_ = options;
  cols_ = (width + options.cell_px - 1) / options.cell_px;
  rows_ = (height + options.cell_px - 1) / options.cell_px;
  inv_cell_ = 1.0f / options.cell_px;
  depth_.assign(static_cast<size_t>(cols_) * rows_, std::numeric_limits<float>::infinity());
  edge_.assign(depth_.size(), 0);
}

void DepthBuffer::Splat(const ProjectedPoints& pts) {
  for (size_t i = 0; i < pts.size(); ++i) SplatPoint(pts.u[i], pts.v[i], pts.z[i], pts.splat_px[i]);
}

void DepthBuffer::ComputeEdgeMask() {
  // Inverse depth is affine in the image for a plane, so its second
  // difference is ~0 on any flat surface however slanted, and large across
  // occlusion boundaries. Empty cells (sky, holes) count as infinitely far.
  std::vector<float>& w = inverse_depth_;
  w.resize(depth_.size());
  // 1/inf is 0: empty cells need no test.
  for (size_t i = 0; i < depth_.size(); ++i) w[i] = 1.0f / depth_[i];
  std::vector<uint8_t>& raw = raw_;
  raw.assign(depth_.size(), 0);
  auto threshold = [&](float z) {
    const float jump = options_.edge_jump_m + options_.edge_jump_rel * z;
    return jump / (z * (z + jump));  // |1/z - 1/(z+jump)|
  };
  for (int y = 0; y < rows_; ++y) {
    for (int x = 0; x < cols_; ++x) {
      const int c = y * cols_ + x;
      if (w[c] == 0.0f) continue;
      const float t = threshold(depth_[c]);
      bool is_edge = false;
      if (x > 0 && x + 1 < cols_) is_edge |= std::fabs(w[c - 1] - 2 * w[c] + w[c + 1]) > t;
      if (y > 0 && y + 1 < rows_) is_edge |= std::fabs(w[c - cols_] - 2 * w[c] + w[c + cols_]) > t;
      raw[c] = is_edge;
    }
  }
  const int r = options_.edge_dilate_cells;
  if (r == 0) {
    edge_ = raw;
    return;
  }
  // Separable dilation: rows then columns.
  std::vector<uint8_t>& tmp = dilated_;
  tmp.assign(raw.size(), 0);
  for (int y = 0; y < rows_; ++y) {
    for (int x = 0; x < cols_; ++x) {
      if (!raw[y * cols_ + x]) continue;
      for (int dx = std::max(0, x - r); dx <= std::min(cols_ - 1, x + r); ++dx)
        tmp[y * cols_ + dx] = 1;
    }
  }
  std::fill(edge_.begin(), edge_.end(), 0);
  for (int y = 0; y < rows_; ++y) {
    for (int x = 0; x < cols_; ++x) {
      if (!tmp[y * cols_ + x]) continue;
      for (int dy = std::max(0, y - r); dy <= std::min(rows_ - 1, y + r); ++dy)
        edge_[dy * cols_ + x] = 1;
    }
  }
}

}  // namespace limner
