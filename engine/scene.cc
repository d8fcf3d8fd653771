#include "engine/scene.h"

#include "engine/core/check.h"

namespace limner {

void SceneOptions::Validate() const {
  LIMNER_CHECK(min_range_m >= 0 && std::isfinite(min_range_m),
               "min_range_m must be >= 0, got " << min_range_m);
  LIMNER_CHECK(max_range_m > min_range_m && std::isfinite(max_range_m),
               "max_range_m must exceed min_range_m, got " << max_range_m);
  LIMNER_CHECK(frustum_margin_px >= 0, "frustum_margin_px must be >= 0");
}

void Scene::Append(const Scene& other) {
  LIMNER_CHECK(origin == other.origin || point_ids.empty(), "scenes with different origins");
  if (point_ids.empty()) origin = other.origin;
  point_ids.insert(point_ids.end(), other.point_ids.begin(), other.point_ids.end());
  positions.insert(positions.end(), other.positions.begin(), other.positions.end());
  normals.insert(normals.end(), other.normals.begin(), other.normals.end());
  spacing.insert(spacing.end(), other.spacing.begin(), other.spacing.end());
  intensity.insert(intensity.end(), other.intensity.begin(), other.intensity.end());
}

void ExtractScene(const SurfaceGeometry& g, const std::vector<float>* intensity, uint32_t first_id,
                  const Camera& camera, const Rigid3d& world_from_camera,
                  const SceneOptions& options, Scene* scene) {
  // camera_from_local = camera_from_world * (origin + p): folded into one
  // float transform so the loop stays in single precision.
  const Rigid3d camera_from_world = world_from_camera.Inverse();
  const Eigen::Matrix3f R = camera_from_world.rotation.toRotationMatrix().cast<float>();
  const Eigen::Vector3f t = (camera_from_world * g.origin).cast<float>();
  if (scene->point_ids.empty()) scene->origin = g.origin;
  const Eigen::Vector3f shift = (g.origin - scene->origin).cast<float>();
  const float min_z = static_cast<float>(options.min_range_m);
  const float max_r2 = static_cast<float>(options.max_range_m * options.max_range_m);
  const double m = options.frustum_margin_px;
  const bool with_intensity = intensity != nullptr && !intensity->empty();

  for (size_t i = 0; i < g.size(); ++i) {
    const Eigen::Vector3f pc = R * g.positions[i] + t;
    if (pc.z() < min_z || pc.squaredNorm() > max_r2) continue;
    const double p[3] = {pc.x(), pc.y(), pc.z()};
    double uv[2];
    if (!camera.Project(p, uv)) continue;
    if (uv[0] < -m || uv[1] < -m || uv[0] > camera.width - 1 + m || uv[1] > camera.height - 1 + m)
      continue;
    scene->point_ids.push_back(first_id + static_cast<uint32_t>(i));
    scene->positions.push_back(g.positions[i] + shift);
    scene->normals.push_back(g.normals[i]);
    scene->spacing.push_back(g.spacing[i]);
    if (with_intensity) scene->intensity.push_back((*intensity)[i]);
  }
}

}  // namespace limner
