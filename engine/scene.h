// The local scene of one image: the map points inside its view frustum up to
// a maximum range, gathered into compact arrays for the per-image stages.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "engine/core/camera.h"
#include "engine/core/rigid3.h"
#include "engine/surface_geometry.h"

namespace limner {

struct SceneOptions {
  double min_range_m = 0.3;
  double max_range_m = 60.0;
  // Points projecting up to this far outside the image are kept too, so a
  // pose refinement that moves the frustum still sees them.
  double frustum_margin_px = 0.0;
  void Validate() const;
};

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

}  // namespace limner
