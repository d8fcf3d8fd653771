#include "engine/color/visibility.h"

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
  // Written as branch-free row loops the compiler vectorizes: this runs once
  // per image over every cell, most of them not near any edge.
  const int cols = cols_, rows = rows_;
  const size_t n = depth_.size();
  inverse_depth_.resize(n);
  raw_.resize(n);  // every cell is written below
  const float* d = depth_.data();
  float* w = inverse_depth_.data();
  uint8_t* raw = raw_.data();
  // 1/inf is 0: empty cells need no test.
  for (size_t i = 0; i < n; ++i) w[i] = 1.0f / d[i];
  const float jump_m = options_.edge_jump_m, jump_rel = options_.edge_jump_rel;
  for (int y = 0; y < rows; ++y) {
    const float* wr = w + static_cast<size_t>(y) * cols;
    const float* dr = d + static_cast<size_t>(y) * cols;
    // Rows without both neighbours skip the vertical test: with up = down =
    // this row the second difference is exactly 0, which never exceeds the
    // (positive) threshold.
    const bool vertical = y > 0 && y + 1 < rows;
    const float* up = vertical ? wr - cols : wr;
    const float* down = vertical ? wr + cols : wr;
    uint8_t* out = raw + static_cast<size_t>(y) * cols;
    // One cell; `horizontal` says whether both row neighbours exist.
    auto cell = [&](int x, bool horizontal) {
      const float wc = wr[x], z = dr[x];
      const float jump = jump_m + jump_rel * z;
      const float t = jump / (z * (z + jump));  // |1/z - 1/(z+jump)|
      const bool h = horizontal && std::fabs(wr[x - 1] - 2 * wc + wr[x + 1]) > t;
      const bool v = std::fabs(up[x] - 2 * wc + down[x]) > t;
      return static_cast<uint8_t>((wc != 0.0f) & (h | v));
    };
    out[0] = cell(0, false);
    for (int x = 1; x + 1 < cols; ++x) {
      const float wc = wr[x], z = dr[x];
      const float jump = jump_m + jump_rel * z;
      const float t = jump / (z * (z + jump));
      const bool h = std::fabs(wr[x - 1] - 2 * wc + wr[x + 1]) > t;
      const bool v = std::fabs(up[x] - 2 * wc + down[x]) > t;
      out[x] = (wc != 0.0f) & (h | v);
    }
    if (cols > 1) out[cols - 1] = cell(cols - 1, false);
  }
  const int r = options_.edge_dilate_cells;
  edge_.resize(n);
  if (r == 0) {
    std::copy(raw_.begin(), raw_.end(), edge_.begin());
    return;
  }
  // Separable dilation, rows then columns, as ORs of shifted rows (the masks
  // hold 0 or 1).
  dilated_.resize(n);
  for (int y = 0; y < rows; ++y) {
    const uint8_t* src = raw + static_cast<size_t>(y) * cols;
    uint8_t* dst = dilated_.data() + static_cast<size_t>(y) * cols;
    std::copy(src, src + cols, dst);
    for (int k = 1; k <= r && k < cols; ++k) {
      for (int x = 0; x + k < cols; ++x) dst[x] |= src[x + k];
      for (int x = k; x < cols; ++x) dst[x] |= src[x - k];
    }
  }
  for (int y = 0; y < rows; ++y) {
    uint8_t* dst = edge_.data() + static_cast<size_t>(y) * cols;
    const int y0 = std::max(0, y - r), y1 = std::min(rows - 1, y + r);
    const uint8_t* src = dilated_.data() + static_cast<size_t>(y0) * cols;
    std::copy(src, src + cols, dst);
    for (int yy = y0 + 1; yy <= y1; ++yy) {
      src = dilated_.data() + static_cast<size_t>(yy) * cols;
      for (int x = 0; x < cols; ++x) dst[x] |= src[x];
    }
  }
}

}  // namespace limner
