#include "engine/image_colorizer.h"

#include <algorithm>
#include <cmath>

#include "engine/core/check.h"

namespace limner {
namespace {

// acos to ~1e-4 rad (Abramowitz & Stegun 4.4.45); libm's is several times
// slower and the score needs nowhere near full precision.
inline float FastAcos(float x) {
  const float ax = std::fabs(x);
  float r = ((-0.0187293f * ax + 0.0742610f) * ax - 0.2121144f) * ax + 1.5707288f;
  r *= std::sqrt(1.0f - ax);
  return x >= 0 ? r : 3.14159265f - r;
}

// Bilinear sampling in 8.8 fixed point: the same colors as float weights to
// within one level, without twelve int-to-float conversions per sample.
inline void SampleRgbFixedPoint(const ImageView& image, float u, float v, uint8_t rgb[3]) {
  int x0 = static_cast<int>(u), y0 = static_cast<int>(v);
  if (x0 >= image.width - 1) x0 = image.width - 2;
  if (y0 >= image.height - 1) y0 = image.height - 2;
  const int ax = static_cast<int>((u - x0) * 256.0f + 0.5f);
  const int ay = static_cast<int>((v - y0) * 256.0f + 0.5f);
  const uint8_t* a = image.data + y0 * image.step + x0 * 3;
  const uint8_t* b = a + image.step;
  for (int ch = 0; ch < 3; ++ch) {
    const int top = a[ch] * (256 - ax) + a[ch + 3] * ax;
    const int bottom = b[ch] * (256 - ax) + b[ch + 3] * ax;
    rgb[2 - ch] = static_cast<uint8_t>((top * (256 - ay) + bottom * ay + 32768) >> 16);
  }
}

// What both projection loops need of a view, in the scene's float frame.
struct SceneView {
  Eigen::Matrix3f R;       // camera_from_world rotation
  Eigen::Vector3f t;       // camera_from_world applied to the scene origin
  Eigen::Vector3f centre;  // camera centre: range and incidence need no rotation
  float max_u, max_v, splat_k;
  SceneView(const Scene& scene, const Camera& camera, const Rigid3d& world_from_camera,
            const VisibilityOptions& options) {
    const Rigid3d camera_from_world = world_from_camera.Inverse();
    R = camera_from_world.rotation.toRotationMatrix().cast<float>();
    t = (camera_from_world * scene.origin).cast<float>();
    centre = (world_from_camera.translation - scene.origin).cast<float>();
    max_u = camera.width - 1, max_v = camera.height - 1;
    splat_k = options.splat_scale * static_cast<float>(0.5 * (camera.fx + camera.fy));
  }
};

// Plumb_bob and rational_polynomial lenses, the hot loop of every scene job:
// blocks of points go through branch-free float loops the compiler
// vectorizes (the generic templated Camera::Project is scalar double and
// cannot skip the rational denominator when it is 1), then a compaction
// pass keeps the points inside the image.
template <bool kRational>
size_t ProjectPolynomial(const Scene& scene, const Camera& camera, const Rigid3d& world_from_camera,
                         const VisibilityOptions& options, ProjectedPoints* out,
                         DepthBuffer* zbuf) {
  const float fx = camera.fx, fy = camera.fy, cx = camera.cx, cy = camera.cy;
  const float k1 = camera.dist[0], k2 = camera.dist[1], p1 = camera.dist[2], p2 = camera.dist[3],
              k3 = camera.dist[4], k4 = camera.dist[5], k5 = camera.dist[6], k6 = camera.dist[7];
  const float max_r2 = static_cast<float>(std::min(camera.max_r2, 1e30));
  const SceneView view(scene, camera, world_from_camera, options);
  const Eigen::Matrix3f& R = view.R;
  const Eigen::Vector3f &t = view.t, &c = view.centre;
  const float max_u = view.max_u, max_v = view.max_v, splat_k = view.splat_k;
  // Plain locals: the loop body must be free of anything the vectorizer
  // sees as control flow (Eigen accessors, std::min's references).
  const float r00 = R(0, 0), r01 = R(0, 1), r02 = R(0, 2), r10 = R(1, 0), r11 = R(1, 1),
              r12 = R(1, 2), r20 = R(2, 0), r21 = R(2, 1), r22 = R(2, 2);
  const float tx = t.x(), ty = t.y(), tz = t.z(), ccx = c.x(), ccy = c.y(), ccz = c.z();
  const float* P = scene.positions.data()->data();
  const float* N = scene.normals.data()->data();
  const float* spacing = scene.spacing.data();

  constexpr size_t kBlock = 256;
  alignas(32) float bu[kBlock], bv[kBlock], bz[kBlock], bs[kBlock], br[kBlock], bc[kBlock];
  alignas(32) int keep[kBlock];
  const size_t n = scene.size();
  size_t m = 0;
  for (size_t base = 0; base < n; base += kBlock) {
    const size_t nb = std::min(kBlock, n - base);
    const float* p = P + 3 * base;
    const float* q = N + 3 * base;
    const float* s = spacing + base;
    for (size_t j = 0; j < nb; ++j) {
      const float X = p[3 * j], Y = p[3 * j + 1], Z = p[3 * j + 2];
      const float xc = r00 * X + r01 * Y + r02 * Z + tx;
      const float yc = r10 * X + r11 * Y + r12 * Z + ty;
      const float zc = r20 * X + r21 * Y + r22 * Z + tz;
      const float iz = 1.0f / zc;
      const float x = xc * iz, y = yc * iz;
      const float r2 = x * x + y * y;
      float radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3));
      if (kRational) radial /= 1 + r2 * (k4 + r2 * (k5 + r2 * k6));
      const float xy2 = 2 * x * y;
      const float u = fx * (x * radial + p1 * xy2 + p2 * (r2 + 2 * x * x)) + cx;
      const float v = fy * (y * radial + p1 * (r2 + 2 * y * y) + p2 * xy2) + cy;
      const float rx = X - ccx, ry = Y - ccy, rz = Z - ccz;
      const float range = std::sqrt(rx * rx + ry * ry + rz * rz);
      // An undetermined (zero) normal counts as grazing.
      const float dot = std::fabs(q[3 * j] * rx + q[3 * j + 1] * ry + q[3 * j + 2] * rz);
      bu[j] = u, bv[j] = v, bz[j] = zc;
      bs[j] = splat_k * s[j] * iz;
      br[j] = range;
      const float cos_inc = dot / (range > 1e-6f ? range : 1e-6f);
      bc[j] = cos_inc < 1.0f ? cos_inc : 1.0f;
      // NaN (behind or at the camera) fails every comparison.
      keep[j] = (zc > 1e-6f) & (r2 < max_r2) & (u >= 0) & (v >= 0) & (u <= max_u) & (v <= max_v);
    }
    for (size_t j = 0; j < nb; ++j) {
      if (!keep[j]) continue;
      out->u[m] = bu[j], out->v[m] = bv[j], out->z[m] = bz[j], out->splat_px[m] = bs[j];
      out->range[m] = br[j], out->cos_incidence[m] = bc[j];
      out->scene_index[m] = static_cast<uint32_t>(base + j);
      if (zbuf) zbuf->SplatPoint(bu[j], bv[j], bz[j], bs[j]);
      ++m;
    }
  }
  return m;
}

struct GenericProjector {
  const Camera& camera;
  bool operator()(const Eigen::Vector3f& pc, float* uv) const {
    return camera.Project(pc.data(), uv);
  }
};

template <typename Projector>
size_t ProjectWith(const Projector& project, const Scene& scene, const Camera& camera,
                   const Rigid3d& world_from_camera, const VisibilityOptions& options,
                   ProjectedPoints* out, DepthBuffer* zbuf) {
  const size_t n = scene.size();
  size_t m = 0;
  const SceneView view(scene, camera, world_from_camera, options);
  const Eigen::Matrix3f& R = view.R;
  const Eigen::Vector3f &t = view.t, &centre = view.centre;
  const float max_u = view.max_u, max_v = view.max_v, splat_k = view.splat_k;
  const Eigen::Vector3f* positions = scene.positions.data();
  const Eigen::Vector3f* normals = scene.normals.data();
  const float* spacing = scene.spacing.data();
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Vector3f pc = R * positions[i] + t;
    float uv[2];
    if (!project(pc, uv)) continue;
    if (!(uv[0] >= 0 && uv[1] >= 0 && uv[0] <= max_u && uv[1] <= max_v)) continue;
    const Eigen::Vector3f ray = positions[i] - centre;
    const float range = ray.norm();
    out->u[m] = uv[0];
    out->v[m] = uv[1];
    out->z[m] = pc.z();
    out->splat_px[m] = splat_k * spacing[i] / pc.z();
    out->range[m] = range;
    // An undetermined (zero) normal counts as grazing.
    out->cos_incidence[m] = std::min(1.0f, std::fabs(normals[i].dot(ray)) / std::max(range, 1e-6f));
    out->scene_index[m] = static_cast<uint32_t>(i);
    if (zbuf) zbuf->SplatPoint(uv[0], uv[1], pc.z(), out->splat_px[m]);
    ++m;
  }
  return m;
}

}  // namespace

void ProjectScene(const Scene& scene, const Camera& camera, const Rigid3d& world_from_camera,
                  const VisibilityOptions& options, ProjectedPoints* out, DepthBuffer* splat_into) {
  const size_t n = scene.size();
  // Sized once and trimmed at the end: push_back's checks cost more than the math.
  out->u.resize(n), out->v.resize(n), out->z.resize(n), out->splat_px.resize(n);
  out->range.resize(n), out->cos_incidence.resize(n), out->scene_index.resize(n);
  const size_t m =
      camera.model == DistortionModel::kEquidistant
          ? ProjectWith(GenericProjector{camera}, scene, camera, world_from_camera, options, out,
                        splat_into)
      : camera.dist[5] != 0 || camera.dist[6] != 0 || camera.dist[7] != 0
          ? ProjectPolynomial<true>(scene, camera, world_from_camera, options, out, splat_into)
          : ProjectPolynomial<false>(scene, camera, world_from_camera, options, out, splat_into);
  out->u.resize(m), out->v.resize(m), out->z.resize(m), out->splat_px.resize(m);
  out->range.resize(m), out->cos_incidence.resize(m), out->scene_index.resize(m);
}

void ColorizeImage(const Scene& scene, const Camera& camera, const Rigid3d& world_from_camera,
                   const ImageView& image, uint16_t image_index, float reprojection_px,
                   const ImageColorizerOptions& options, CandidateList* out,
                   ImageColorizeStats* stats) {
  LIMNER_CHECK(image.width == camera.width && image.height == camera.height,
               "image is " << image.width << "x" << image.height << " but camera '" << camera.name
                           << "' is " << camera.width << "x" << camera.height);
  const VisibilityOptions& vis = options.visibility;
  // Reused per thread: a scene job runs image after image on the same worker.
  thread_local ProjectedPoints pts;
  thread_local DepthBuffer zbuf;
  zbuf.Reset(camera.width, camera.height, vis);
  ProjectScene(scene, camera, world_from_camera, vis, &pts, &zbuf);
  zbuf.ComputeEdgeMask();

  const float border = vis.border_px;
  const float max_u = camera.width - 1 - border, max_v = camera.height - 1 - border;
  const float f_mean = static_cast<float>(0.5 * (camera.fx + camera.fy));
  const float cell_px = static_cast<float>(vis.cell_px);
  ImageColorizeStats s;
  s.scene_points = scene.size();
  s.projected = pts.size();
  size_t next = out->size();
  out->resize(next + pts.size());
  // The depth cell and the pixels of a point are scattered loads that miss
  // the cache (a 1.3 MB z-buffer, a 4 MB image): ask for them a few points
  // ahead so the misses overlap instead of stalling one by one.
  constexpr size_t kPrefetchAhead = 16;
  const float* depth_data = zbuf.depth_data();
  for (size_t k = 0; k < pts.size(); ++k) {
    if (k + kPrefetchAhead < pts.size()) {
      const float pu = pts.u[k + kPrefetchAhead], pv = pts.v[k + kPrefetchAhead];
      __builtin_prefetch(depth_data + zbuf.cell_of(pu, pv));
      const uint8_t* px =
          image.data + static_cast<size_t>(pv) * image.step + static_cast<size_t>(pu) * 3;
      __builtin_prefetch(px);
      __builtin_prefetch(px + image.step);
    }
    const uint32_t i = pts.scene_index[k];
    const float z = pts.z[k];
    const float range = pts.range[k];
    const float cos_inc = pts.cos_incidence[k];
    const int cell = zbuf.cell_of(pts.u[k], pts.v[k]);
    const float base_tol = vis.depth_tolerance_m + vis.depth_tolerance_rel * z;
    const float nearest = zbuf.depth(cell);
    if (z > nearest + base_tol) {
      // On a slanted surface one cell spans a range of depths, and the flat
      // splats of neighbours sit nearer still: widen the tolerance by the
      // depth change across (splat radius + cell) at this incidence before
      // calling the point hidden. Far, grazing ground needs the wide cap.
      const float tan_inc = std::min(
          20.0f, std::sqrt(std::max(0.0f, 1 - cos_inc * cos_inc)) / std::max(cos_inc, 1e-3f));
      const float slope_term = tan_inc * (pts.splat_px[k] + cell_px) * z / f_mean;
      if (z > nearest + base_tol + slope_term) {
        ++s.occluded;
        continue;
      }
    }
    Candidate c;
    c.flags = 0;
    c.score = 0;
    c.point = scene.point_ids[i];
    c.image = image_index;
    if (zbuf.edge(cell)) {
      c.flags |= kCandidateAtDepthEdge;
      ++s.at_edge;
    }
    const float u = pts.u[k], v = pts.v[k];
    if (u < border || v < border || u > max_u || v > max_v) {
      c.flags |= kCandidateNearBorder;
      ++s.near_border;
    }
    SampleRgbFixedPoint(image, u, v, c.rgb);
    c.u = u;
    c.v = v;
    c.incidence_deg = FastAcos(cos_inc) * static_cast<float>(180.0 / M_PI);
    c.range_m = range;
    c.reprojection_px = reprojection_px;
    (*out)[next++] = c;
  }
  out->resize(next);
  s.candidates = pts.size() - s.occluded;
  if (stats) *stats = s;
}

}  // namespace limner
