// Target-free 3D-2D estimation of one image's pose against its local scene,
// starting from the coarse pose: LiDAR depth-discontinuity and intensity
// edges against the image's edges, coarse search then Ceres on SE(3).
#pragma once

#include <string>

#include "engine/core/camera.h"
#include "engine/core/rigid3.h"
#include "engine/image_view.h"
#include "engine/scene.h"

namespace limner {

struct AlignOptions {
  // Bounds of the coarse search around the start (the coarse pose is a guess).
  double search_rotation_deg = 6.0;
  double search_translation_m = 0.35;
  int threads = 1;  // the per-image job is single-threaded by default
  void Validate() const;
};

struct AlignResult {
  Rigid3d world_from_camera;     // refined, or the start when rejected
  std::string status = "coarse"; // "refined" when accepted
  std::string reason;            // why it was rejected (empty when refined)
  double reprojection_error_px = 0;  // robust RMS point-to-edge distance, full resolution
  double score_before = 0, score_after = 0;  // alignment cost at start and end (lower is better)
  int edge_points = 0;
  double time_ms = 0;
  double time_edges_ms = 0, time_search_ms = 0, time_refine_ms = 0;
};

// `scene` should be extracted at the coarse pose with a frustum margin and
// carry intensity when the map has it.
AlignResult AlignImage(const Scene& scene, const Camera& camera,
                       const Rigid3d& coarse_world_from_camera, const ImageView& image,
                       const AlignOptions& options);

}  // namespace limner
