// LiDAR side of the edge alignment: the scene points that should lie on
// image edges when seen from a given pose.
//  - depth edges: visible points on the near side of a depth discontinuity
//    of a z-buffer rendered at that pose (the far side's silhouette is an
//    occlusion artefact of the viewpoint, so it is never used);
//  - intensity edges: visible points brighter than a neighbour on the same
//    surface by a large fraction of the scene's intensity range.
// Hidden points are culled with the same z-buffer, so calling this again
// as the pose moves re-culls them.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "engine/color/scene.h"
#include "engine/core/camera.h"

namespace limner {

struct LidarEdgeOptions {
  int cell_px = 2;            // z-buffer cell size
  float splat_scale = 0.75f;  // splat radius = splat_scale * spacing * f / z
  int max_splat_cells = 10;
  float occlusion_tol_m = 0.2f;  // hidden if something is nearer by more than tol_m + rel * z
  float occlusion_tol_rel = 0.03f;
  float jump_m = 0.3f;  // a depth edge: the neighbour is farther by jump_m + rel * z
  float jump_rel = 0.05f;
  int probe_cells = 2;               // probe this many cells beyond the point's own splat
  bool intensity_edges = true;       // false: depth edges only (intensity without signal)
  float intensity_contrast = 0.10f;  // fraction of the visible intensity range (P2..P98)
  float intensity_keep = 0.6f;       // and at most this fraction of the contrasts above it
  int intensity_probe_cells = 8;     // search this far for the neighbour along rows/columns
  float border_px = 6.0f;            // points this close to the image border are ignored
  int bucket_px = 6;                 // at most one edge point of each kind per bucket
  int max_points = 1200;             // per kind
  void Validate() const;
};

enum LidarEdgeKind : uint8_t { kDepthEdge = 1, kIntensityEdge = 2 };

struct LidarEdges {
  std::vector<Eigen::Vector3f> points;  // scene-local positions (Scene::positions frame)
  std::vector<uint8_t> kind;
  size_t visible = 0;  // visible scene points at the pose
  int depth_edges = 0, intensity_edges = 0;
  size_t size() const { return points.size(); }
};

// camera_from_local maps scene-local positions to the camera frame.
void ExtractLidarEdges(const Scene& scene, const Camera& camera,
                       const Eigen::Matrix3d& R_camera_local, const Eigen::Vector3d& t_camera_local,
                       const LidarEdgeOptions& options, LidarEdges* out);

}  // namespace limner
