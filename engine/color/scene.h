// The local scene of one image: the map points inside its view frustum up to
// a maximum range, gathered into compact arrays for the per-image stages.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "engine/color/surface_geometry.h"
#include "engine/core/camera.h"
#include "engine/core/rigid3.h"

namespace limner {

struct SceneOptions {
  double min_range_m = 0.3;
  double max_range_m = 60.0;
  // Points projecting up to this far outside the image are kept too, so a
  // pose refinement that moves the frustum still sees them.
  double frustum_margin_px = 0.0;
  // Keeps each point with this probability, decided by a hash of its
  // source_index (the same points whatever the path or the tiling): bounds
  // the alignment scene of huge maps. 1 keeps every point.
  double sample_fraction = 1.0;
  void Validate() const;
};

// Whether SceneOptions::sample_fraction keeps this point.
bool SampledPoint(uint32_t source_index, double fraction);

struct Scene {
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();  // positions are relative to it
  std::vector<uint32_t> point_ids;                   // source_index of each point
  std::vector<Eigen::Vector3f> positions;
  std::vector<Eigen::Vector3f> normals;
  std::vector<float> spacing;
  std::vector<float> intensity;  // empty when the map has none
  size_t size() const { return point_ids.size(); }
  void Append(const Scene& other);  // same origin required
};

// Culls `geometry` (point i has source_index first_id + i) against the frustum.
void ExtractScene(const SurfaceGeometry& geometry, const std::vector<float>* intensity,
                  uint32_t first_id, const Camera& camera, const Rigid3d& world_from_camera,
                  const SceneOptions& options, Scene* scene);

// Same, where point i has source_index ids[i] (a tile's points), and the
// caller has set scene->origin. Positions are re-expressed relative to it in
// double precision (tile-relative float -> world -> scene-relative float)
// before culling, so a scene cut from tiles holds (and culls) the positions a
// scene cut from the whole map would, when both use the same origin (up to
// the tiles' own float rounding).
void ExtractSceneWithIds(const SurfaceGeometry& geometry, const std::vector<float>* intensity,
                         const uint32_t* ids, const Camera& camera,
                         const Rigid3d& world_from_camera, const SceneOptions& options,
                         Scene* scene);

// Sorts a scene's points by source_index, the order a scene cut from the
// whole map has, so the per-image stages see the same input either way.
void SortSceneByPointId(Scene* scene);

// Where the per-image job gets its scenes from: the whole map in memory, or
// the tile store (storage/coloring_session.cc). Extract fills an empty scene
// with the points inside the frustum of `options`, in source_index order.
// Must be callable from several jobs at once.
class SceneSource {
 public:
  virtual ~SceneSource() = default;
  virtual void Extract(const Camera& camera, const Rigid3d& world_from_camera,
                       const SceneOptions& options, Scene* scene) const = 0;
  // An upper bound of Extract's scene size, cheap (no points are culled),
  // so a job can bound its memory before extracting.
  virtual size_t EstimatePoints(const Camera& camera, const Rigid3d& world_from_camera,
                                const SceneOptions& options) const = 0;
};

// The whole map's geometry (the in-memory path); neither is owned.
class InMemorySceneSource : public SceneSource {
 public:
  InMemorySceneSource(const SurfaceGeometry& geometry, const std::vector<float>* intensity)
      : geometry_(geometry), intensity_(intensity) {}
  void Extract(const Camera& camera, const Rigid3d& world_from_camera, const SceneOptions& options,
               Scene* scene) const override;
  size_t EstimatePoints(const Camera&, const Rigid3d&, const SceneOptions&) const override {
    return geometry_.size();
  }

 private:
  const SurfaceGeometry& geometry_;
  const std::vector<float>* intensity_;
};

// The origin the in-memory path puts a map's local frame at: the centre of
// its bounding box, rounded to whole metres. The store path uses it too, so
// both see the same float positions.
Eigen::Vector3d MapOrigin(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi);

}  // namespace limner
