#include "engine/align/nid.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "engine/align/project_block.h"
#include "engine/core/check.h"

namespace limner {

void NidImagePyramid::Build(const ImageView& image, int levels, double highpass_sigma_px) {
  LIMNER_CHECK(image.data != nullptr && image.width > 8 && image.height > 8, "empty image");
  LIMNER_CHECK(levels >= 1 && levels <= 6, "NID levels must be in [1, 6]");
  const cv::Mat bgr(image.height, image.width, CV_8UC3, const_cast<uint8_t*>(image.data),
                    image.step);
  cv::Mat gray;
  cv::cvtColor(bgr, gray, cv::COLOR_BGR2GRAY);
  if (highpass_sigma_px > 0) {
    cv::Mat low;
    cv::GaussianBlur(gray, low, cv::Size(0, 0), highpass_sigma_px);
    cv::Mat g16, l16, d;
    gray.convertTo(g16, CV_16S);
    low.convertTo(l16, CV_16S);
    cv::subtract(g16, l16, d);
    d.convertTo(gray, CV_8U, 1.0, 128.0);
  }
  // Equalization table from the full-resolution histogram.
  std::vector<double> hist(256, 0);
  for (int y = 0; y < gray.rows; y += 2) {
    const uint8_t* row = gray.ptr<uint8_t>(y);
    for (int x = 0; x < gray.cols; x += 2) ++hist[row[x]];
  }
  const double total = std::accumulate(hist.begin(), hist.end(), 0.0);
  float lut[256];
  double acc = 0;
  for (int v = 0; v < 256; ++v) {
    const double mid = acc + 0.5 * hist[v];
    acc += hist[v];
    lut[v] = static_cast<float>((kNidBins - 1) * mid / std::max(1.0, total));
  }
  cv::Mat blurred;
  cv::GaussianBlur(gray, blurred, cv::Size(0, 0), 1.0);
  levels_.clear();
  cv::Mat cur = blurred;
  for (int l = 0; l < levels; ++l) {
    if (l > 0) {
      if (cur.cols < 32 || cur.rows < 32) break;
      cv::Mat down;
      cv::pyrDown(cur, down);
      cur = down;
    }
    Level lv;
    lv.width = cur.cols;
    lv.height = cur.rows;
    lv.scale = 1 << l;
    lv.bins.resize(static_cast<size_t>(cur.cols) * cur.rows);
    for (int y = 0; y < cur.rows; ++y) {
      const uint8_t* row = cur.ptr<uint8_t>(y);
      float* out = &lv.bins[static_cast<size_t>(y) * cur.cols];
      for (int x = 0; x < cur.cols; ++x) out[x] = lut[row[x]];
    }
    levels_.push_back(std::move(lv));
  }
}

void CollectNidSamples(const Scene& scene, const Camera& camera, const Eigen::Matrix3d& R_d,
                       const Eigen::Vector3d& t_d, const NidSampleOptions& o, NidSamples* out) {
  out->local.clear();
  out->bin.clear();
  out->frac.clear();
  if (scene.intensity.size() != scene.size() || scene.size() == 0) return;
  const Eigen::Matrix3f R = R_d.cast<float>();
  const Eigen::Vector3f t = t_d.cast<float>();
  const int W = camera.width, H = camera.height;
  const float inv_cell = 1.0f / o.cell_px;
  const int cols = (W + o.cell_px - 1) / o.cell_px, rows = (H + o.cell_px - 1) / o.cell_px;
  const float splat_k =
      o.splat_scale * static_cast<float>(0.5 * (camera.fx + camera.fy)) * inv_cell;
  struct P {
    float u, v, z;
    uint32_t index;
    int r;
  };
  std::vector<P> pts;
  pts.reserve(scene.size() / 2);
  // Blocked, vectorized projection (see project_block.h), kept points in
  // scene order.
  const align_internal::BlockProjector projector(camera, R, t, o.border_px, o.border_px,
                                                 W - 1 - o.border_px, H - 1 - o.border_px);
  align_internal::ProjectedPoints block;
  for (size_t base = 0; base < scene.size(); base += align_internal::kProjectBlock) {
    const size_t n = std::min(align_internal::kProjectBlock, scene.size() - base);
    projector.Project(scene.positions, base, n, &block);
    for (size_t j = 0; j < n; ++j) {
      if (!block.keep[j]) continue;
      const size_t i = base + j;
      const float z = block.z[j];
      const int r =
          static_cast<int>(std::min<float>(o.max_splat_cells, splat_k * scene.spacing[i] / z));
      pts.push_back({block.u[j], block.v[j], z, static_cast<uint32_t>(i), r});
    }
  }
  std::vector<float> depth(static_cast<size_t>(cols) * rows,
                           std::numeric_limits<float>::infinity());
  for (const P& p : pts) {
    const int cx = static_cast<int>(p.u * inv_cell), cy = static_cast<int>(p.v * inv_cell);
    const int x0 = std::max(0, cx - p.r), x1 = std::min(cols - 1, cx + p.r);
    const int y0 = std::max(0, cy - p.r), y1 = std::min(rows - 1, cy + p.r);
    for (int y = y0; y <= y1; ++y) {
      float* d = &depth[static_cast<size_t>(y) * cols];
      for (int x = x0; x <= x1; ++x) d[x] = std::min(d[x], p.z);
    }
  }
  std::vector<uint32_t> vis;
  vis.reserve(pts.size());
  for (const P& p : pts) {
    const size_t c =
        static_cast<size_t>(p.v * inv_cell) * cols + static_cast<size_t>(p.u * inv_cell);
    if (p.z > depth[c] + o.occlusion_tol_m + o.occlusion_tol_rel * p.z) continue;
    vis.push_back(p.index);
  }
  if (vis.size() > o.max_points) {
    std::vector<uint32_t> thin;
    thin.reserve(o.max_points);
    const double step = static_cast<double>(vis.size()) / o.max_points;
    for (size_t k = 0; k < o.max_points; ++k) thin.push_back(vis[static_cast<size_t>(k * step)]);
    vis.swap(thin);
  }
  if (vis.size() < 2) return;
  std::vector<float> value(vis.size());
  for (size_t k = 0; k < vis.size(); ++k) value[k] = scene.intensity[vis[k]];
  if (o.local_contrast_px > 0) {
    // Window means from an integral image over cells of the visible points.
    const int cp = std::max(2, o.local_contrast_px / 4);
    const int gc = W / cp + 2, gr = H / cp + 2;
    std::vector<double> sum((gc + 1) * static_cast<size_t>(gr + 1), 0.0),
        cnt((gc + 1) * static_cast<size_t>(gr + 1), 0.0);
    std::vector<int> cell_x(vis.size()), cell_y(vis.size());
    std::vector<size_t> idx_of(scene.size(), 0);
    for (size_t k = 0; k < pts.size(); ++k) idx_of[pts[k].index] = k;
    for (size_t k = 0; k < vis.size(); ++k) {
      const P& p = pts[idx_of[vis[k]]];
      cell_x[k] = std::min(gc - 1, static_cast<int>(p.u / cp));
      cell_y[k] = std::min(gr - 1, static_cast<int>(p.v / cp));
      sum[(cell_y[k] + 1) * static_cast<size_t>(gc + 1) + cell_x[k] + 1] += value[k];
      cnt[(cell_y[k] + 1) * static_cast<size_t>(gc + 1) + cell_x[k] + 1] += 1;
    }
    for (int y = 1; y <= gr; ++y)
      for (int x = 1; x <= gc; ++x) {
        const size_t i = y * static_cast<size_t>(gc + 1) + x;
        sum[i] += sum[i - 1] + sum[i - gc - 1] - sum[i - gc - 2];
        cnt[i] += cnt[i - 1] + cnt[i - gc - 1] - cnt[i - gc - 2];
      }
    const int rad = std::max(1, o.local_contrast_px / cp);
    std::vector<float> out(vis.size());
    for (size_t k = 0; k < vis.size(); ++k) {
      const int x0 = std::max(0, cell_x[k] - rad), x1 = std::min(gc - 1, cell_x[k] + rad) + 1;
      const int y0 = std::max(0, cell_y[k] - rad), y1 = std::min(gr - 1, cell_y[k] + rad) + 1;
      auto box = [&](const std::vector<double>& a) {
        return a[y1 * static_cast<size_t>(gc + 1) + x1] - a[y0 * static_cast<size_t>(gc + 1) + x1] -
               a[y1 * static_cast<size_t>(gc + 1) + x0] + a[y0 * static_cast<size_t>(gc + 1) + x0];
      };
      out[k] = value[k] - static_cast<float>(box(sum) / std::max(1.0, box(cnt)));
    }
    value.swap(out);
  }
  // Rank equalization of the intensity (ties share their mean rank).
  std::vector<uint32_t> order(vis.size());
  std::iota(order.begin(), order.end(), 0u);
  std::sort(order.begin(), order.end(),
            [&](uint32_t a, uint32_t b) { return value[a] < value[b]; });
  std::vector<float> coord(vis.size());
  const double denom = static_cast<double>(vis.size() - 1);
  for (size_t a = 0; a < order.size();) {
    size_t b = a;
    const float v = value[order[a]];
    while (b + 1 < order.size() && value[order[b + 1]] == v) ++b;
    const float c = static_cast<float>((kNidBins - 1) * (0.5 * (a + b)) / denom);
    for (size_t k = a; k <= b; ++k) coord[order[k]] = c;
    a = b + 1;
  }
  out->local.reserve(vis.size());
  out->bin.reserve(vis.size());
  out->frac.reserve(vis.size());
  for (size_t k = 0; k < vis.size(); ++k) {
    const float c = std::min<float>(kNidBins - 1 - 1e-4f, std::max(0.0f, coord[k]));
    const int b = static_cast<int>(c);
    out->local.push_back(scene.positions[vis[k]]);
    out->bin.push_back(static_cast<uint8_t>(b));
    out->frac.push_back(c - b);
  }
}

namespace {

// Soft-binned joint histogram of LiDAR bins vs image bins, and its NID.
struct JointHistogram {
  double joint[kNidBins + 1][kNidBins + 1] = {};
  size_t used = 0;

  // Adds one sample at level pixel (c, r), which must be inside the level.
  void Add(const NidImagePyramid::Level& level, float c, float r, int li, float lf) {
    const int x0 = static_cast<int>(c), y0 = static_cast<int>(r);
    const float fx = c - x0, fy = r - y0;
    const float* a = &level.bins[static_cast<size_t>(y0) * level.width + x0];
    const float* b = a + level.width;
    const float g = (1 - fy) * ((1 - fx) * a[0] + fx * a[1]) + fy * ((1 - fx) * b[0] + fx * b[1]);
    const int gi = std::min(kNidBins - 2, static_cast<int>(g));
    const float gf = std::min(1.0f, g - gi);
    joint[li][gi] += (1 - lf) * (1 - gf);
    joint[li][gi + 1] += (1 - lf) * gf;
    joint[li + 1][gi] += lf * (1 - gf);
    joint[li + 1][gi + 1] += lf * gf;
    ++used;
  }

  NidValue Value() const {
    NidValue out;
    out.used = used;
    if (used < 16) return out;
    const double n = static_cast<double>(used);
    double hx = 0, hy = 0, hxy = 0;
    double mx[kNidBins + 1] = {}, my[kNidBins + 1] = {};
    for (int i = 0; i <= kNidBins; ++i)
      for (int j = 0; j <= kNidBins; ++j) {
        const double p = joint[i][j] / n;
        mx[i] += p;
        my[j] += p;
        if (p > 0) hxy -= p * std::log(p);
      }
    for (int i = 0; i <= kNidBins; ++i) {
      if (mx[i] > 0) hx -= mx[i] * std::log(mx[i]);
      if (my[i] > 0) hy -= my[i] * std::log(my[i]);
    }
    out.nid = hxy > 0 ? 2.0 - (hx + hy) / hxy : 1.0;
    return out;
  }
};

}  // namespace

NidValue EvaluateNid(const NidSamples& s, const Camera& camera, const Eigen::Matrix3f& R,
                     const Eigen::Vector3f& t, const NidImagePyramid::Level& level) {
  JointHistogram h;
  const float inv_s = 1.0f / level.scale;
  const float max_c = level.width - 1.001f, max_r = level.height - 1.001f;
  for (size_t k = 0; k < s.size(); ++k) {
    const Eigen::Vector3f pc = R * s.local[k] + t;
    float uv[2];
    if (!camera.Project(pc.data(), uv)) continue;
    const float c = (uv[0] + 0.5f) * inv_s - 0.5f, r = (uv[1] + 0.5f) * inv_s - 0.5f;
    if (!(c >= 0 && r >= 0 && c <= max_c && r <= max_r)) continue;
    h.Add(level, c, r, s.bin[k], s.frac[k]);
  }
  return h.Value();
}

void PrepareNidSamples(const NidSamples& s, const Camera& camera, const Eigen::Matrix3f& R,
                       const Eigen::Vector3f& t, NidLinearSamples* out) {
  *out = NidLinearSamples();
  out->pc.reserve(s.size());
  const float h = 1e-3f;  // normalized coordinates: ~1 px at f = 1000
  for (size_t k = 0; k < s.size(); ++k) {
    const Eigen::Vector3f pc = R * s.local[k] + t;
    float uv[2], ux[2], uy[2];
    if (!camera.Project(pc.data(), uv)) continue;
    const float x = pc.x() / pc.z(), y = pc.y() / pc.z();
    const float px[3] = {x + h, y, 1}, py[3] = {x, y + h, 1};
    if (!camera.Project(px, ux) || !camera.Project(py, uy)) continue;
    out->pc.push_back(pc);
    out->xn.emplace_back(x, y);
    out->uv.emplace_back(uv[0], uv[1]);
    out->J.emplace_back((ux[0] - uv[0]) / h, (uy[0] - uv[0]) / h, (ux[1] - uv[1]) / h,
                        (uy[1] - uv[1]) / h);
    out->bin.push_back(s.bin[k]);
    out->frac.push_back(s.frac[k]);
  }
  const size_t n = out->size();
  for (auto& a : out->soa) a.resize(n);
  for (size_t k = 0; k < n; ++k) {
    const float v[11] = {out->pc[k].x(), out->pc[k].y(), out->pc[k].z(), out->xn[k].x(),
                         out->xn[k].y(), out->uv[k].x(), out->uv[k].y(), out->J[k][0],
                         out->J[k][1],   out->J[k][2],   out->J[k][3]};
    for (int a = 0; a < 11; ++a) out->soa[a][k] = v[a];
  }
}

NidValue EvaluateNidLinear(const NidLinearSamples& s, const Eigen::Matrix3f& dR,
                           const Eigen::Vector3f& dt, const NidImagePyramid::Level& level) {
  JointHistogram h;
  const float inv_s = 1.0f / level.scale;
  const float max_c = level.width - 1.001f, max_r = level.height - 1.001f;
  const float r00 = dR(0, 0), r01 = dR(0, 1), r02 = dR(0, 2), r10 = dR(1, 0), r11 = dR(1, 1),
              r12 = dR(1, 2), r20 = dR(2, 0), r21 = dR(2, 1), r22 = dR(2, 2);
  const float tx = dt.x(), ty = dt.y(), tz = dt.z();
  const float *px = s.soa[0].data(), *py = s.soa[1].data(), *pz = s.soa[2].data();
  const float *xnx = s.soa[3].data(), *xny = s.soa[4].data(), *u0 = s.soa[5].data();
  const float *v0 = s.soa[6].data(), *j0 = s.soa[7].data(), *j1 = s.soa[8].data();
  const float *j2 = s.soa[9].data(), *j3 = s.soa[10].data();
  // Blocks: a branch-free projection the compiler vectorizes, then the
  // scattered histogram updates in sample order (same sums as one loop).
  constexpr size_t kBlock = 64;
  alignas(32) float cs[kBlock], rs[kBlock];
  alignas(32) int ok[kBlock];
  const size_t n = s.size();
  for (size_t b = 0; b < n; b += kBlock) {
    const size_t m = std::min(kBlock, n - b);
    for (size_t i = 0; i < m; ++i) {
      const size_t k = b + i;
      const float x = r00 * px[k] + r01 * py[k] + r02 * pz[k] + tx;
      const float y = r10 * px[k] + r11 * py[k] + r12 * pz[k] + ty;
      const float z = r20 * px[k] + r21 * py[k] + r22 * pz[k] + tz;
      const int front = z > 1e-3f;
      const float zs = std::max(z, 1e-3f);  // behind the camera: any finite value
      const float dx = x / zs - xnx[k], dy = y / zs - xny[k];
      const float u = u0[k] + j0[k] * dx + j1[k] * dy;
      const float v = v0[k] + j2[k] * dx + j3[k] * dy;
      const float c = (u + 0.5f) * inv_s - 0.5f, r = (v + 0.5f) * inv_s - 0.5f;
      cs[i] = c;
      rs[i] = r;
      ok[i] = front & int(c >= 0) & int(r >= 0) & int(c <= max_c) & int(r <= max_r);
    }
    for (size_t i = 0; i < m; ++i)
      if (ok[i]) h.Add(level, cs[i], rs[i], s.bin[b + i], s.frac[b + i]);
  }
  return h.Value();
}

}  // namespace limner
