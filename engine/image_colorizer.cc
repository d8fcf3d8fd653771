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

inline uint8_t RoundToByte(float v) { return static_cast<uint8_t>(v + 0.5f); }

// The hot loop of every scene job: float math with the distortion model's
// constants hoisted, and the rational denominator skipped when it is 1
// (plumb_bob), which the generic templated Camera::Project cannot know.
// Equidistant lenses take the generic path.
struct PolynomialProjector {
  float fx, fy, cx, cy, k1, k2, k3, p1, p2, k4, k5, k6, max_r2;
  bool rational;
  explicit PolynomialProjector(const Camera& c)
      : fx(c.fx), fy(c.fy), cx(c.cx), cy(c.cy), k1(c.dist[0]), k2(c.dist[1]), k3(c.dist[4]),
        p1(c.dist[2]), p2(c.dist[3]), k4(c.dist[5]), k5(c.dist[6]), k6(c.dist[7]),
        max_r2(static_cast<float>(std::min(c.max_r2, 1e30))),
        rational(c.dist[5] != 0 || c.dist[6] != 0 || c.dist[7] != 0) {}
  bool operator()(const Eigen::Vector3f& pc, float* uv) const {
    if (!(pc.z() > 1e-6f)) return false;
    const float iz = 1.0f / pc.z();
    const float x = pc.x() * iz, y = pc.y() * iz;
    const float r2 = x * x + y * y;
    if (!(r2 < max_r2)) return false;
    float radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3));
    if (rational) radial /= 1 + r2 * (k4 + r2 * (k5 + r2 * k6));
    const float xy2 = 2 * x * y;
    uv[0] = fx * (x * radial + p1 * xy2 + p2 * (r2 + 2 * x * x)) + cx;
    uv[1] = fy * (y * radial + p1 * (r2 + 2 * y * y) + p2 * xy2) + cy;
    return true;
  }
};

struct GenericProjector {
  const Camera& camera;
  bool operator()(const Eigen::Vector3f& pc, float* uv) const { return camera.Project(pc.data(), uv); }
};

template <typename Projector>
size_t ProjectWith(const Projector& project, const Scene& scene, const Camera& camera,
                   const Rigid3d& world_from_camera, const VisibilityOptions& options,
                   ProjectedPoints* out) {
  const size_t n = scene.size();
  size_t m = 0;
  const Rigid3d camera_from_world = world_from_camera.Inverse();
  const Eigen::Matrix3f R = camera_from_world.rotation.toRotationMatrix().cast<float>();
  const Eigen::Vector3f t = (camera_from_world * scene.origin).cast<float>();
  // The camera centre in the scene's frame: range and incidence need no rotation.
  const Eigen::Vector3f centre = (world_from_camera.translation - scene.origin).cast<float>();
  const float max_u = camera.width - 1, max_v = camera.height - 1;
  const float splat_k = options.splat_scale * static_cast<float>(0.5 * (camera.fx + camera.fy));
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
    out->cos_incidence[m] =
        std::min(1.0f, std::fabs(normals[i].dot(ray)) / std::max(range, 1e-6f));
    out->scene_index[m] = static_cast<uint32_t>(i);
    ++m;
  }
  return m;
}

}  // namespace

void ProjectScene(const Scene& scene, const Camera& camera, const Rigid3d& world_from_camera,
                  const VisibilityOptions& options, ProjectedPoints* out) {
  const size_t n = scene.size();
  // Sized once and trimmed at the end: push_back's checks cost more than the math.
  out->u.resize(n), out->v.resize(n), out->z.resize(n), out->splat_px.resize(n);
  out->range.resize(n), out->cos_incidence.resize(n), out->scene_index.resize(n);
  const size_t m =
      camera.model == DistortionModel::kEquidistant
          ? ProjectWith(GenericProjector{camera}, scene, camera, world_from_camera, options, out)
          : ProjectWith(PolynomialProjector(camera), scene, camera, world_from_camera, options,
                        out);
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
  ProjectScene(scene, camera, world_from_camera, vis, &pts);

  DepthBuffer zbuf(camera.width, camera.height, vis);
  zbuf.Splat(pts);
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
  for (size_t k = 0; k < pts.size(); ++k) {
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
    Candidate& c = (*out)[next++];
    c.flags = 0;
    c.score = 0;
    c.point = scene.point_ids[i];
    c.image = image_index;
    if (zbuf.edge(cell)) {
      c.flags |= kCandidateAtDepthEdge;
      ++s.at_edge;
    }
    if (pts.u[k] < border || pts.v[k] < border || pts.u[k] > max_u || pts.v[k] > max_v) {
      c.flags |= kCandidateNearBorder;
      ++s.near_border;
    }
    float rgb[3];
    image.SampleRgb(pts.u[k], pts.v[k], rgb);
    for (int ch = 0; ch < 3; ++ch) c.rgb[ch] = RoundToByte(rgb[ch]);
    c.u = pts.u[k];
    c.v = pts.v[k];
    c.incidence_deg = FastAcos(cos_inc) * static_cast<float>(180.0 / M_PI);
    c.range_m = range;
    c.reprojection_px = reprojection_px;
  }
  out->resize(next);
  s.candidates = pts.size() - s.occluded;
  if (stats) *stats = s;
}

}  // namespace limner
