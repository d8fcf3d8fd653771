// Road-marking agreement: an independent check of a camera pose on road
// scenes, used to audit reference poses and refined ones alike.
//
// Painted markings (lane lines, crosswalks, arrows) are retro-reflective: the
// LiDAR returns them far brighter than asphalt, and the camera sees them as
// thin bright stripes. The score is the normalized cross-correlation between
// the intensity of the ground points and the image's white top-hat (gray
// minus its morphological opening: bright structures narrower than the
// element) at the points' projections. The alignment itself never uses it,
// so where it and a reference disagree it is evidence about the reference.
#pragma once

#include <vector>

#include "engine/color/scene.h"
#include "engine/core/camera.h"
#include "engine/core/image_view.h"
#include "engine/core/rigid3.h"

namespace limner {

struct MarkingOptions {
  int tophat_px = 61;    // element diameter: wider than the widest marking in the image
  double blur_px = 3.0;  // Gaussian sigma on the top-hat: a smooth, searchable score
  double up_cos = 0.95;  // ground: normal within ~18 deg of the camera's up axis
  double below_m = 1.0;  // and at least this far below the camera centre
  int min_points = 500;  // fewer ground points in the image: no score
  // Rotation search around a pose (camera frame, translation held). Roll
  // (about the optical axis) is held too unless search_roll: markings ahead
  // of the camera pin pitch and yaw, while roll trades against the lane
  // lines' slopes and wanders to the search bound on scenes with few
  // markings (measured on OpenCalib ours1).
  bool search_roll = false;
  double search_deg = 0.6;
  double search_min_step_deg = 0.01;
  void Validate() const;
};

// The image side, built once per image.
class MarkingImage {
 public:
  void Build(const ImageView& image, const MarkingOptions& options);
  int width() const { return width_; }
  int height() const { return height_; }
  float at(int x, int y) const { return data_[static_cast<size_t>(y) * width_ + x]; }

 private:
  int width_ = 0, height_ = 0;
  std::vector<float> data_;
};

// The LiDAR side: the scene's ground points and their intensities, chosen
// once at `world_from_camera` (the camera's up axis there decides "ground").
struct MarkingPoints {
  std::vector<Eigen::Vector3d> world;
  std::vector<double> intensity;
  size_t size() const { return world.size(); }
};
// Whether a point with this normal faces `up` (unit) within acos(up_cos).
// Normals are unoriented (either sign is ground); a zero normal is one the
// geometry could not determine, so the point's surface is unknown: no.
bool FacesUp(const Eigen::Vector3f& normal, const Eigen::Vector3d& up, double up_cos);

MarkingPoints SelectMarkingPoints(const Scene& scene, const Rigid3d& world_from_camera,
                                  const MarkingOptions& options);

struct MarkingScore {
  bool valid = false;  // enough ground points in the image, and both sides vary
  double ncc = 0;
  int points = 0;
};
MarkingScore ScoreMarkings(const MarkingPoints& points, const Camera& camera,
                           const Rigid3d& world_from_camera, const MarkingImage& image,
                           const MarkingOptions& options);

// The rotation (camera frame, each axis within search_deg of `start`) that maximizes
// the score, translation held: a pattern search with a halving step.
struct MarkingOptimum {
  MarkingScore score;
  Rigid3d world_from_camera;
};
MarkingOptimum OptimizeMarkingRotation(const MarkingPoints& points, const Camera& camera,
                                       const Rigid3d& start, const MarkingImage& image,
                                       const MarkingOptions& options);

}  // namespace limner
