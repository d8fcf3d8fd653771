#include "engine/color/scene.h"

#include <algorithm>
#include <numeric>

#include "engine/core/check.h"

namespace limner {

void SceneOptions::Validate() const {
  LIMNER_CHECK(min_range_m >= 0 && std::isfinite(min_range_m),
               "min_range_m must be >= 0, got " << min_range_m);
  LIMNER_CHECK(max_range_m > min_range_m && std::isfinite(max_range_m),
               "max_range_m must exceed min_range_m, got " << max_range_m);
  LIMNER_CHECK(frustum_margin_px >= 0, "frustum_margin_px must be >= 0");
  LIMNER_CHECK(sample_fraction > 0 && sample_fraction <= 1,
               "sample_fraction must be in (0, 1], got " << sample_fraction);
}

bool SampledPoint(uint32_t source_index, double fraction) {
  if (fraction >= 1) return true;
  // splitmix64's finalizer: well mixed, so any fraction keeps a uniform subset.
  uint64_t z = source_index + 0x9e3779b97f4a7c15ull;
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
  z ^= z >> 31;
  return static_cast<double>(z >> 11) < fraction * static_cast<double>(uint64_t{1} << 53);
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

namespace {

void ExtractSceneImpl(const SurfaceGeometry& g, const std::vector<float>* intensity,
                      uint32_t first_id, const uint32_t* ids, const Camera& camera,
                      const Rigid3d& world_from_camera, const SceneOptions& options, Scene* scene) {
  // camera_from_local = camera_from_world * (origin + p): folded into one
  // float transform so the loop stays in single precision. Tile points
  // (ids given) are first re-expressed relative to the scene's origin, then
  // culled exactly as the whole map's points would be.
  const Rigid3d camera_from_world = world_from_camera.Inverse();
  const Eigen::Matrix3f R = camera_from_world.rotation.toRotationMatrix().cast<float>();
  if (ids == nullptr && scene->point_ids.empty()) scene->origin = g.origin;
  const Eigen::Vector3d& frame = ids != nullptr ? scene->origin : g.origin;
  const Eigen::Vector3f t = (camera_from_world * frame).cast<float>();
  const Eigen::Vector3f shift = (g.origin - scene->origin).cast<float>();
  const Eigen::Vector3d tile_shift = g.origin - scene->origin;
  const float min_z = static_cast<float>(options.min_range_m);
  const float max_r2 = static_cast<float>(options.max_range_m * options.max_range_m);
  const double m = options.frustum_margin_px;
  const bool with_intensity = intensity != nullptr && !intensity->empty();
  const bool sampled = options.sample_fraction < 1;

  for (size_t i = 0; i < g.size(); ++i) {
    const uint32_t id = ids != nullptr ? ids[i] : first_id + static_cast<uint32_t>(i);
    if (sampled && !SampledPoint(id, options.sample_fraction)) continue;
    const Eigen::Vector3f local = ids != nullptr
                                      ? (g.positions[i].cast<double>() + tile_shift).cast<float>()
                                      : g.positions[i];
    const Eigen::Vector3f pc = R * local + t;
    if (pc.z() < min_z || pc.squaredNorm() > max_r2) continue;
    const double p[3] = {pc.x(), pc.y(), pc.z()};
    double uv[2];
    if (!camera.Project(p, uv)) continue;
    if (uv[0] < -m || uv[1] < -m || uv[0] > camera.width - 1 + m || uv[1] > camera.height - 1 + m)
      continue;
    scene->point_ids.push_back(id);
    scene->positions.push_back(ids != nullptr ? local : Eigen::Vector3f(local + shift));
    scene->normals.push_back(g.normals[i]);
    scene->spacing.push_back(g.spacing[i]);
    if (with_intensity) scene->intensity.push_back((*intensity)[i]);
  }
}

}  // namespace

void ExtractScene(const SurfaceGeometry& g, const std::vector<float>* intensity, uint32_t first_id,
                  const Camera& camera, const Rigid3d& world_from_camera,
                  const SceneOptions& options, Scene* scene) {
  ExtractSceneImpl(g, intensity, first_id, nullptr, camera, world_from_camera, options, scene);
}

void ExtractSceneWithIds(const SurfaceGeometry& g, const std::vector<float>* intensity,
                         const uint32_t* ids, const Camera& camera,
                         const Rigid3d& world_from_camera, const SceneOptions& options,
                         Scene* scene) {
  LIMNER_CHECK(ids != nullptr, "ExtractScene: null point ids");
  ExtractSceneImpl(g, intensity, 0, ids, camera, world_from_camera, options, scene);
}

void SortSceneByPointId(Scene* scene) {
  const size_t n = scene->size();
  if (std::is_sorted(scene->point_ids.begin(), scene->point_ids.end())) return;
  std::vector<uint32_t> order(n);
  std::iota(order.begin(), order.end(), 0u);
  std::sort(order.begin(), order.end(),
            [&](uint32_t a, uint32_t b) { return scene->point_ids[a] < scene->point_ids[b]; });
  auto permute = [&](auto* values) {
    if (values->empty()) return;
    std::remove_reference_t<decltype(*values)> sorted(values->size());
    for (size_t k = 0; k < n; ++k) sorted[k] = (*values)[order[k]];
    values->swap(sorted);
  };
  permute(&scene->point_ids);
  permute(&scene->positions);
  permute(&scene->normals);
  permute(&scene->spacing);
  permute(&scene->intensity);
}

void InMemorySceneSource::Extract(const Camera& camera, const Rigid3d& world_from_camera,
                                  const SceneOptions& options, Scene* scene) const {
  ExtractScene(geometry_, intensity_, 0, camera, world_from_camera, options, scene);
}

Eigen::Vector3d MapOrigin(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi) {
  // As EstimateSurfaceGeometry places its origin.
  return (0.5 * (lo + hi)).array().round().matrix();
}

}  // namespace limner
