#include "engine/align/lidar_edges.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "engine/align/project_block.h"
#include "engine/align/thin_evenly.h"
#include "engine/core/check.h"

namespace limner {

void LidarEdgeOptions::Validate() const {
  LIMNER_CHECK(cell_px >= 1 && cell_px <= 16, "lidar edge cell_px must be in [1, 16]");
  LIMNER_CHECK(splat_scale >= 0 && max_splat_cells >= 0, "splat options must be >= 0");
  LIMNER_CHECK(jump_m > 0 && jump_rel >= 0 && occlusion_tol_m >= 0 && occlusion_tol_rel >= 0,
               "depth thresholds must be positive");
  LIMNER_CHECK(probe_cells >= 1 && probe_cells <= 16, "probe_cells must be in [1, 16]");
  LIMNER_CHECK(intensity_contrast > 0, "intensity_contrast must be > 0");
  LIMNER_CHECK(bucket_px >= 1 && max_points >= 1, "bucket_px and max_points must be >= 1");
}

namespace {

constexpr float kInf = std::numeric_limits<float>::infinity();

struct Projected {
  float u, v, z;
  uint32_t index;
  int16_t splat;  // cells
};

}  // namespace

void ExtractLidarEdges(const Scene& scene, const Camera& camera,
                       const Eigen::Matrix3d& R_camera_local, const Eigen::Vector3d& t_camera_local,
                       const LidarEdgeOptions& o, LidarEdges* out) {
  out->points.clear();
  out->kind.clear();
  out->visible = 0;
  out->depth_edges = out->intensity_edges = 0;
  const Eigen::Matrix3f R = R_camera_local.cast<float>();
  const Eigen::Vector3f t = t_camera_local.cast<float>();
  const int W = camera.width, H = camera.height;
  const float border = o.border_px;
  const float max_u = W - 1 - border, max_v = H - 1 - border;
  const float inv_cell = 1.0f / o.cell_px;
  const int cols = (W + o.cell_px - 1) / o.cell_px, rows = (H + o.cell_px - 1) / o.cell_px;
  const float splat_k =
      o.splat_scale * static_cast<float>(0.5 * (camera.fx + camera.fy)) * inv_cell;

  // 1. Project.
  std::vector<Projected> pts;
  pts.reserve(scene.size() / 2);
  // Blocks of branch-free projection (every scene point, at every call),
  // then the kept ones in scene order.
  const align_internal::BlockProjector projector(
      camera, R, t, 0.0f, 0.0f, static_cast<float>(W - 1), static_cast<float>(H - 1));
  align_internal::ProjectedPoints block;
  for (size_t base = 0; base < scene.size(); base += align_internal::kProjectBlock) {
    const size_t n = std::min(align_internal::kProjectBlock, scene.size() - base);
    projector.Project(scene.positions, base, n, &block);
    for (size_t j = 0; j < n; ++j) {
      if (!block.keep[j]) continue;
      const size_t i = base + j;
      const float z = block.z[j];
      const float r = std::min<float>(o.max_splat_cells, splat_k * scene.spacing[i] / z);
      pts.push_back({block.u[j], block.v[j], z, static_cast<uint32_t>(i), static_cast<int16_t>(r)});
    }
  }

  // 2. Z-buffer with the index of the nearest point per cell.
  std::vector<float> depth(static_cast<size_t>(cols) * rows, kInf);
  std::vector<uint32_t> owner(depth.size(), UINT32_MAX);
  for (uint32_t k = 0; k < pts.size(); ++k) {
    const Projected& p = pts[k];
    const int cx = static_cast<int>(p.u * inv_cell), cy = static_cast<int>(p.v * inv_cell);
    const int r = p.splat;
    const int x0 = std::max(0, cx - r), x1 = std::min(cols - 1, cx + r);
    const int y0 = std::max(0, cy - r), y1 = std::min(rows - 1, cy + r);
    for (int y = y0; y <= y1; ++y) {
      float* drow = &depth[static_cast<size_t>(y) * cols];
      uint32_t* orow = &owner[static_cast<size_t>(y) * cols];
      for (int x = x0; x <= x1; ++x) {
        if (p.z < drow[x]) drow[x] = p.z, orow[x] = k;
      }
    }
  }

  // 3. Visible points; intensity range over them.
  const bool with_intensity =
      o.intensity_edges && (scene.intensity.size() == scene.size() && !scene.intensity.empty());
  std::vector<uint32_t> visible;
  visible.reserve(pts.size());
  for (uint32_t k = 0; k < pts.size(); ++k) {
    const Projected& p = pts[k];
    const int c = static_cast<int>(p.v * inv_cell) * cols + static_cast<int>(p.u * inv_cell);
    if (p.z > depth[c] + o.occlusion_tol_m + o.occlusion_tol_rel * p.z) continue;
    visible.push_back(k);
  }
  out->visible = visible.size();
  // Each visible point in its own cell only: the nearest neighbours along a
  // scan line for the intensity contrast (the splats above are too wide).
  std::vector<uint32_t> own(depth.size(), UINT32_MAX);
  for (uint32_t k : visible) {
    const Projected& p = pts[k];
    const size_t c =
        static_cast<size_t>(p.v * inv_cell) * cols + static_cast<size_t>(p.u * inv_cell);
    if (own[c] == UINT32_MAX || pts[own[c]].z > p.z) own[c] = k;
  }
  float contrast_threshold = kInf;
  if (with_intensity && visible.size() > 100) {
    std::vector<float> vals;
    vals.reserve(visible.size() / 4 + 1);
    for (size_t j = 0; j < visible.size(); j += 4)
      vals.push_back(scene.intensity[pts[visible[j]].index]);
    const size_t lo = vals.size() * 2 / 100, hi = vals.size() * 98 / 100;
    std::nth_element(vals.begin(), vals.begin() + lo, vals.end());
    const float p_lo = vals[lo];
    std::nth_element(vals.begin(), vals.begin() + hi, vals.end());
    const float p_hi = vals[hi];
    if (p_hi > p_lo) contrast_threshold = o.intensity_contrast * (p_hi - p_lo);
  }

  // 4. Edge tests by probing the z-buffer beyond the point's own splat.
  const int bcols = (W + o.bucket_px - 1) / o.bucket_px,
            brows = (H + o.bucket_px - 1) / o.bucket_px;
  std::vector<int32_t> depth_bucket(static_cast<size_t>(bcols) * brows, -1);
  std::vector<int32_t> inten_bucket(depth_bucket.size(), -1);
  std::vector<float> depth_strength(visible.size(), 0), inten_strength(visible.size(), 0);
  // Inverse depth is affine in the image on any plane, so a depth edge is a
  // jump of the second difference of 1/z (as in DepthBuffer), tested along
  // rows and columns. Along a column a sparse scanner's rings leave gaps and
  // a slanted ground reads as steps: a column is only used where the point's
  // neighbour on the opposite side is a 3D neighbour (dense enough).
  auto probe = [&](int cx, int cy, int dx, int dy, int from, int to, size_t* cell) {
    for (int s = from; s <= to; ++s) {
      const int x = cx + dx * s, y = cy + dy * s;
      if (x < 0 || y < 0 || x >= cols || y >= rows) return false;
      const size_t c = static_cast<size_t>(y) * cols + x;
      if (std::isfinite(depth[c]) || s == to) {
        *cell = c;
        return true;
      }
    }
    return false;
  };
  const int dirs[4][2] = {{1, 0}, {-1, 0}, {0, 1}, {0, -1}};
  for (uint32_t j = 0; j < visible.size(); ++j) {
    const Projected& p = pts[visible[j]];
    if (p.u < border || p.v < border || p.u > max_u || p.v > max_v) continue;
    const int cx = static_cast<int>(p.u * inv_cell), cy = static_cast<int>(p.v * inv_cell);
    const float jump = o.jump_m + o.jump_rel * p.z;
    const float w_threshold = jump / (p.z * (p.z + jump));
    const float w0 = 1.0f / p.z;
    const Eigen::Vector3f& P = scene.positions[p.index];
    const float near3d = 3.0f * std::max(scene.spacing[p.index], 1e-3f);
    float dstrength = 0;
    for (const auto& d : dirs) {
      const bool vertical = d[1] != 0;
      size_t c_far, c_back;
      if (!probe(cx, cy, d[0], d[1], p.splat + 1, p.splat + o.probe_cells, &c_far)) continue;
      const bool have_back =
          probe(cx, cy, -d[0], -d[1], p.splat + 1, p.splat + o.probe_cells, &c_back) &&
          std::isfinite(depth[c_back]);
      const bool back_dense =
          have_back && (scene.positions[pts[owner[c_back]].index] - P).norm() < near3d;
      const float dz = depth[c_far];
      if (!std::isfinite(dz)) {
        // Nothing behind: a silhouette against the sky when looking
        // sideways; above/below it is usually the scanner's field of view.
        if (!vertical) dstrength = std::max(dstrength, 1.0f);
        continue;
      }
      if (!vertical || back_dense) {
        const float w_far = 1.0f / dz;
        const float w_back = have_back ? 1.0f / depth[c_back] : w0;
        const float second = w0 - w_far - (w_back - w0);  // > 0: the far side recedes
        if (w0 - w_far > w_threshold && second > w_threshold) {
          dstrength = std::max(dstrength, 0.5f + std::min(1.0f, (dz - p.z) / (4 * jump)));
          continue;
        }
      }
    }
    const size_t b =
        static_cast<size_t>(p.v / o.bucket_px) * bcols + static_cast<size_t>(p.u / o.bucket_px);
    if (dstrength > 0) {
      depth_strength[j] = dstrength;
      if (depth_bucket[b] < 0 || depth_strength[depth_bucket[b]] < dstrength ||
          (depth_strength[depth_bucket[b]] == dstrength && pts[visible[depth_bucket[b]]].z > p.z))
        depth_bucket[b] = static_cast<int32_t>(j);
    }
  }
  // Intensity edges: the step between the mean intensity of the two
  // half-windows (k cells, 3 cells wide) on either side of a point along rows
  // and columns, only with 3D neighbours on the same surface (no depth
  // edges mixed in); averaging beats the reflectivity noise of dense maps.
  // Non-maximum suppression along the step's axis keeps the points at the
  // step itself.
  if (with_intensity) {
    const int k = o.intensity_probe_cells;
    std::vector<float> strength(visible.size(), 0.0f);
    std::vector<int8_t> axis(visible.size(), -1);
    std::vector<int32_t> own_j(depth.size(), -1);
    for (uint32_t j = 0; j < visible.size(); ++j) {
      const Projected& p = pts[visible[j]];
      const size_t c =
          static_cast<size_t>(p.v * inv_cell) * cols + static_cast<size_t>(p.u * inv_cell);
      if (own[c] == visible[j]) own_j[c] = static_cast<int32_t>(j);
    }
    // The window sums read the own-cell points' depth, position and
    // intensity from one padded copy of the grid (empty and outside cells at
    // infinite depth, which fails the same-surface test), not through
    // own -> pts -> scene: the same values and tests without the dependent
    // random loads and bounds checks of ~100 cells per point.
    struct OwnCell {
      float z;
      Eigen::Vector3f position;
      float intensity;
    };
    const int pad = k;
    const int pcols = cols + 2 * pad, prows = rows + 2 * pad;
    // Reused across calls (~7 MB at 1280x1024): a fresh allocation of it
    // page-faults on every call, which cost more system time than the
    // gathers save.
    static thread_local std::vector<OwnCell> grid;
    grid.assign(static_cast<size_t>(pcols) * prows, OwnCell{kInf, Eigen::Vector3f::Zero(), 0.0f});
    for (int y = 0; y < rows; ++y)
      for (int x = 0; x < cols; ++x) {
        const uint32_t q = own[static_cast<size_t>(y) * cols + x];
        if (q == UINT32_MAX) continue;
        OwnCell& g = grid[static_cast<size_t>(y + pad) * pcols + x + pad];
        g.z = pts[q].z;
        g.position = scene.positions[pts[q].index];
        g.intensity = scene.intensity[pts[q].index];
      }
    for (uint32_t j = 0; j < visible.size(); ++j) {
      const Projected& p = pts[visible[j]];
      if (p.u < border || p.v < border || p.u > max_u || p.v > max_v) continue;
      if (depth_strength[j] > 0) continue;
      const int cx = static_cast<int>(p.u * inv_cell), cy = static_cast<int>(p.v * inv_cell);
      const float same_tol = o.occlusion_tol_m + o.occlusion_tol_rel * p.z;
      const Eigen::Vector3f& P = scene.positions[p.index];
      const float reach =
          (k + 2) * o.cell_px * p.z / static_cast<float>(camera.fx) + 3.0f * scene.spacing[p.index];
      for (int ax = 0; ax < 2; ++ax) {
        float sum[2] = {0, 0};
        int cnt[2] = {0, 0};
        for (int side = 0; side < 2; ++side) {
          const int sign = side ? 1 : -1;
          for (int st = 1; st <= k; ++st)
            for (int w = -1; w <= 1; ++w) {
              const int x = cx + (ax == 0 ? sign * st : w), y = cy + (ax == 0 ? w : sign * st);
              const OwnCell& g = grid[static_cast<size_t>(y + pad) * pcols + x + pad];
              if (std::fabs(g.z - p.z) > same_tol) continue;
              if ((g.position - P).squaredNorm() > reach * reach) continue;
              sum[side] += g.intensity;
              ++cnt[side];
            }
        }
        if (cnt[0] == 0 || cnt[1] == 0) continue;
        const float step = std::fabs(sum[1] / cnt[1] - sum[0] / cnt[0]);
        if (step > strength[j]) strength[j] = step, axis[j] = static_cast<int8_t>(ax);
      }
    }
    std::vector<float> strong;
    for (float v : strength)
      if (v > contrast_threshold) strong.push_back(v);
    if (!strong.empty()) {
      const size_t q = std::min(strong.size() - 1,
                                static_cast<size_t>((1.0f - o.intensity_keep) * strong.size()));
      std::nth_element(strong.begin(), strong.begin() + q, strong.end());
      const float t = std::max(contrast_threshold, strong[q]);
      for (uint32_t j = 0; j < visible.size(); ++j) {
        if (strength[j] < t) continue;
        const Projected& p = pts[visible[j]];
        const int cx = static_cast<int>(p.u * inv_cell), cy = static_cast<int>(p.v * inv_cell);
        bool is_max = true;
        for (int st = -3; st <= 3 && is_max; ++st) {
          if (st == 0) continue;
          const int x = cx + (axis[j] == 0 ? st : 0), y = cy + (axis[j] == 0 ? 0 : st);
          if (x < 0 || y < 0 || x >= cols || y >= rows) continue;
          const int32_t o2 = own_j[static_cast<size_t>(y) * cols + x];
          if (o2 >= 0 && strength[o2] > strength[j]) is_max = false;
        }
        if (!is_max) continue;
        const size_t b =
            static_cast<size_t>(p.v / o.bucket_px) * bcols + static_cast<size_t>(p.u / o.bucket_px);
        inten_strength[j] = strength[j];
        if (inten_bucket[b] < 0 || inten_strength[inten_bucket[b]] < strength[j])
          inten_bucket[b] = static_cast<int32_t>(j);
      }
    }
  }
  std::vector<uint32_t> depth_sel, inten_sel;
  for (int32_t j : depth_bucket)
    if (j >= 0) depth_sel.push_back(visible[j]);
  for (int32_t j : inten_bucket)
    if (j >= 0) inten_sel.push_back(visible[j]);
  ThinEvenly(&depth_sel, o.max_points);
  ThinEvenly(&inten_sel, o.max_points);
  out->depth_edges = static_cast<int>(depth_sel.size());
  out->intensity_edges = static_cast<int>(inten_sel.size());
  out->points.reserve(depth_sel.size() + inten_sel.size());
  for (uint32_t k : depth_sel) {
    out->points.push_back(scene.positions[pts[k].index]);
    out->kind.push_back(kDepthEdge);
  }
  for (uint32_t k : inten_sel) {
    out->points.push_back(scene.positions[pts[k].index]);
    out->kind.push_back(kIntensityEdge);
  }
}

}  // namespace limner
