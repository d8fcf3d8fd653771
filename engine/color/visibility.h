// Visibility of sparse LiDAR points in one view: a coarse z-buffer whose
// splats grow as points get closer (sized by the local point spacing, so
// gaps between scan lines do not let hidden surfaces show through), a depth
// tolerance that widens on slanted surfaces, and a mask of depth
// discontinuities where colors bleed across edges.
#pragma once

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "engine/core/default_init_allocator.h"

namespace limner {

struct VisibilityOptions {
  int cell_px = 2;                    // z-buffer cell size in pixels
  float splat_scale = 0.75f;          // splat radius = splat_scale * spacing * f / z
  int max_splat_cells = 12;           // caps the splat of very close points
  float depth_tolerance_m = 0.15f;    // a point is hidden if something is nearer by more than
  float depth_tolerance_rel = 0.02f;  // tol = abs + rel * range + slope term
  float edge_jump_m = 0.3f;           // depth steps larger than this (+ rel * z) are edges
  float edge_jump_rel = 0.05f;
  int edge_dilate_cells = 1;  // grows the edge mask on both sides
  float border_px = 16.0f;    // candidates this close to the border are flagged
  void Validate() const;
};

// Projected points of one view, in structure-of-arrays form.
struct ProjectedPoints {
  template <typename T>
  using Array = std::vector<T, DefaultInitAllocator<T>>;
  Array<float> u, v, z;        // pixel and depth (camera z)
  Array<float> splat_px;       // splat radius in pixels
  Array<float> range;          // distance to the camera centre
  Array<float> cos_incidence;  // |cos| of the angle between normal and ray
  Array<uint32_t> scene_index;
  void clear() {
    u.clear(), v.clear(), z.clear(), splat_px.clear(), range.clear(), cos_incidence.clear();
    scene_index.clear();
  }
  size_t size() const { return u.size(); }
};

class DepthBuffer {
 public:
  DepthBuffer() = default;
  DepthBuffer(int image_width, int image_height, const VisibilityOptions& options);
  // Clears the buffer for a new view, keeping its allocations: a worker
  // colors image after image, and fresh megabyte buffers cost page faults.
  void Reset(int image_width, int image_height, const VisibilityOptions& options);
  void Splat(const ProjectedPoints& points);
  // One point's splat: a square of cells around (u, v), radius splat_px,
  // keeping the nearest depth. (u, v) must lie inside the image.
  void SplatPoint(float u, float v, float z, float splat_px) {
    SplatCells(static_cast<int>(u * inv_cell_), static_cast<int>(v * inv_cell_),
               std::min(options_.max_splat_cells, static_cast<int>(splat_px * inv_cell_)), z);
  }
  // The same with the cell (cx, cy) of (u, v) and the radius in cells
  // (<= max_splat_cells()) already computed, by callers that compute them
  // for many points in vectorized loops.
  void SplatCells(int cx, int cy, int r, float z) {
    if (r == 0) {
      float& d = depth_[cy * cols_ + cx];
      d = std::min(d, z);
      return;
    }
    const int x0 = std::max(0, cx - r), x1 = std::min(cols_ - 1, cx + r);
    const int y0 = std::max(0, cy - r), y1 = std::min(rows_ - 1, cy + r);
    for (int y = y0; y <= y1; ++y) {
      float* row = &depth_[y * cols_];
      for (int x = x0; x <= x1; ++x) row[x] = std::min(row[x], z);
    }
  }
  // Marks cells at depth discontinuities (second difference of inverse depth
  // above the jump threshold), dilated by edge_dilate_cells.
  void ComputeEdgeMask();

  int cell_of(float u, float v) const {
    return static_cast<int>(v * inv_cell_) * cols_ + static_cast<int>(u * inv_cell_);
  }
  float depth(int cell) const { return depth_[cell]; }
  const float* depth_data() const { return depth_.data(); }
  bool edge(int cell) const { return edge_[cell] != 0; }
  const uint8_t* edge_data() const { return edge_.data(); }  // 0 or 1 per cell
  float inv_cell() const { return inv_cell_; }
  int max_splat_cells() const { return options_.max_splat_cells; }
  int cols() const { return cols_; }
  int rows() const { return rows_; }

 private:
  VisibilityOptions options_;
  int cols_ = 0, rows_ = 0;
  float inv_cell_ = 1;
  std::vector<float> depth_;
  std::vector<uint8_t> edge_;
  std::vector<float> inverse_depth_;    // scratch of ComputeEdgeMask
  std::vector<uint8_t> raw_, dilated_;  // scratch of ComputeEdgeMask
};

}  // namespace limner
