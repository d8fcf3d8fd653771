// Vertical structure that both sensors see on a street: poles and tree
// trunks in the LiDAR scene, thin vertical stripes in the image, and the
// image's vertical vanishing direction (which fixes the camera's roll about
// the world's vertical without any correspondence). Used by the
// road-structure fallback of the alignment (road_structure.h).
#pragma once

#include <Eigen/Core>
#include <vector>

#include "engine/color/scene.h"
#include "engine/core/camera.h"
#include "engine/core/image_view.h"
#include "engine/core/rigid3.h"

namespace limner {

struct VerticalOptions {
  // LiDAR poles: columns of cell_m x cell_m on the ground plane holding at
  // least min_points points between band_lo_m and band_hi_m above the local
  // ground (the 5th percentile height of its ground_cell_m cell), spanning
  // most of that band without a gap of max_gap_m, with few points in the
  // ring of cells around them at those heights (a wall or a hedge is not a
  // pole). The band sits below tree crowns, so trunks count and crowns do not.
  double cell_m = 0.3;
  double ground_cell_m = 2.0;
  double band_lo_m = 0.5, band_hi_m = 2.5;
  int min_points = 5;
  double max_gap_m = 0.7;
  double max_ring_ratio = 1.0 / 3.0;  // ring points / column points
  double keep_above_m = 3.0;          // points kept up to band_hi_m + this

  // Image stripes: white plus black top-hat with a horizontal line element
  // of stripe_px (bright and dark structures narrower than it), averaged
  // over stripe_rows rows and blurred by stripe_blur_px.
  int stripe_px = 41;
  int stripe_rows = 15;
  double stripe_blur_px = 3.0;

  // Image vertical: line segments (LSD) at least min_segment_px long and
  // within max_segment_tilt_deg of the image's columns; the direction they
  // all meet at is found by reweighted least squares with a Cauchy scale of
  // segment_sigma (sine of the angle); a segment within 2 * segment_sigma is
  // an inlier, and min_inliers of them make the estimate valid.
  double min_segment_px = 30.0;
  double max_segment_tilt_deg = 15.0;
  double segment_sigma = 0.003;
  int min_inliers = 4;
  void Validate() const;
};

// The scene's pole points (world coordinates) given the world's up.
std::vector<Eigen::Vector3d> SelectPolePoints(const Scene& scene, const Eigen::Vector3d& up_world,
                                              const VerticalOptions& options);

// The image side of the pole score.
class StripeImage {
 public:
  void Build(const ImageView& image, const VerticalOptions& options);
  // Mean stripe response at the points' projections in standard deviations
  // above the image's mean response; 0 with fewer than min_points in view.
  double ZScore(const std::vector<Eigen::Vector3d>& world_points, const Camera& camera,
                const Rigid3d& world_from_camera, int min_points = 20) const;

 private:
  int width_ = 0, height_ = 0;
  std::vector<float> data_;
  double mean_ = 0, sd_ = 1;
};

struct ImageVertical {
  bool valid = false;
  Eigen::Vector3d down_camera = Eigen::Vector3d::UnitY();  // the world's down, camera frame
  int segments = 0, inliers = 0;
  // Roll of that direction in the image plane (degrees, camera x over y).
  double RollDeg() const;
};
ImageVertical EstimateImageVertical(const ImageView& image, const Camera& camera,
                                    const VerticalOptions& options);

// The roll (degrees) at which a pose shows the world's down direction in the
// image plane: the same quantity as ImageVertical::RollDeg, from the pose.
double PoseRollDeg(const Rigid3d& world_from_camera, const Eigen::Vector3d& up_world);

// The ground plane through `ground` (world points) by reweighted PCA: the
// points p with up.dot(p) + offset = 0; `hint` decides the normal's sign.
// Returns the hint through the median height when too few points.
struct GroundPlane {
  Eigen::Vector3d up = Eigen::Vector3d::UnitZ();
  double offset = 0;
  double Height(const Eigen::Vector3d& p) const { return up.dot(p) + offset; }
};
GroundPlane FitGroundPlane(const std::vector<Eigen::Vector3d>& ground, const Eigen::Vector3d& hint);

}  // namespace limner
