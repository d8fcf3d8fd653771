#include "engine/image_colorizer.h"

#include <algorithm>
#include <cmath>

#include "engine/core/check.h"

namespace limner {

void ProjectScene(const Scene& scene, const Camera& camera, const Rigid3d& world_from_camera,
                  const VisibilityOptions& options, ProjectedPoints* out) {
  out->clear();
  const size_t n = scene.size();
  out->u.reserve(n), out->v.reserve(n), out->z.reserve(n), out->splat_px.reserve(n);
  out->scene_index.reserve(n);
  const Rigid3d camera_from_world = world_from_camera.Inverse();
  const Eigen::Matrix3f R = camera_from_world.rotation.toRotationMatrix().cast<float>();
  const Eigen::Vector3f t = (camera_from_world * scene.origin).cast<float>();
  const float max_u = camera.width - 1, max_v = camera.height - 1;
  const float splat_k = options.splat_scale * static_cast<float>(0.5 * (camera.fx + camera.fy));
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Vector3f pc = R * scene.positions[i] + t;
    float uv[2];
    if (!camera.Project(pc.data(), uv)) continue;
    if (!(uv[0] >= 0 && uv[1] >= 0 && uv[0] <= max_u && uv[1] <= max_v)) continue;
    out->u.push_back(uv[0]);
    out->v.push_back(uv[1]);
    out->z.push_back(pc.z());
    out->splat_px.push_back(splat_k * scene.spacing[i] / pc.z());
    out->scene_index.push_back(static_cast<uint32_t>(i));
  }
}

void ColorizeImage(const Scene& scene, const Camera& camera, const Rigid3d& world_from_camera,
                   const ImageView& image, uint16_t image_index, float reprojection_px,
                   const ImageColorizerOptions& options, CandidateList* out,
                   ImageColorizeStats* stats) {
  LIMNER_CHECK(image.width == camera.width && image.height == camera.height,
               "image is " << image.width << "x" << image.height << " but camera '" << camera.name
                           << "' is " << camera.width << "x" << camera.height);
  const VisibilityOptions& vis = options.visibility;
  ProjectedPoints pts;
  ProjectScene(scene, camera, world_from_camera, vis, &pts);

  DepthBuffer zbuf(camera.width, camera.height, vis);
  zbuf.Splat(pts);
  zbuf.ComputeEdgeMask();

  const Eigen::Vector3f camera_center =
      (world_from_camera.translation - scene.origin).cast<float>();
  const float border = vis.border_px;
  const float max_u = camera.width - 1 - border, max_v = camera.height - 1 - border;
  const float f_mean = static_cast<float>(0.5 * (camera.fx + camera.fy));
  ImageColorizeStats s;
  s.scene_points = scene.size();
  s.projected = pts.size();
  out->reserve(out->size() + pts.size());
  for (size_t k = 0; k < pts.size(); ++k) {
    const uint32_t i = pts.scene_index[k];
    const float z = pts.z[k];
    const Eigen::Vector3f ray = scene.positions[i] - camera_center;
    const float range = ray.norm();
    const Eigen::Vector3f& n = scene.normals[i];
    // cos of the incidence angle; an undetermined normal counts as grazing.
    const float cos_inc = std::min(1.0f, std::fabs(n.dot(ray)) / std::max(range, 1e-6f));
    const float tan_inc = std::min(5.0f, std::sqrt(std::max(0.0f, 1 - cos_inc * cos_inc)) /
                                             std::max(cos_inc, 1e-3f));
    // On a slanted surface, neighbours' flat splats sit nearer than the point
    // by up to splat radius * depth slope: widen the tolerance by that much.
    const float slope_term = tan_inc * pts.splat_px[k] * z / f_mean;
    const float tol = vis.depth_tolerance_m + vis.depth_tolerance_rel * z + slope_term;
    const int cell = zbuf.cell_of(pts.u[k], pts.v[k]);
    if (z > zbuf.depth(cell) + tol) {
      ++s.occluded;
      continue;
    }
    Candidate c;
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
    for (int ch = 0; ch < 3; ++ch) c.rgb[ch] = static_cast<uint8_t>(std::lround(rgb[ch]));
    c.u = pts.u[k];
    c.v = pts.v[k];
    c.incidence_deg = std::acos(cos_inc) * static_cast<float>(180.0 / M_PI);
    c.range_m = range;
    c.reprojection_px = reprojection_px;
    out->push_back(c);
  }
  s.candidates = pts.size() - s.occluded;
  if (stats) *stats = s;
}

}  // namespace limner
