// The joint photometric step across overlapping images: the poses of every
// image of a session are adjusted together so that the map points they share
// agree in gray value, each image's gray (with an affine exposure a_i I + b_i)
// against one free value per point. The LiDAR points stay where the map puts
// them and each image's own alignment is a prior, so a lone image with few
// edges (its own alignment rejected) is pulled into place by the neighbours
// it overlaps, and refined images are made consistent with each other.
//
// A photometric bundle adjustment with the structure fixed: Ceres on SE(3)
// (unit quaternion manifold), Huber loss, coarse to fine over a Gaussian
// pyramid of each image. Which image sees which point comes from the first
// pass's candidates (visibility was decided there), each point's position
// from a candidate's pixel and range at the pose that produced it.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <vector>

#include "engine/core/camera.h"
#include "engine/core/image_view.h"
#include "engine/core/rigid3.h"

namespace limner {

struct JointPhotometricOptions {
  bool enabled = true;
  // Sampled shared points per image (the sample is a hash of the point id,
  // so it is the same whatever the order of the images).
  size_t samples_per_image = 3000;
  // An image joins with at least this many shared points (points it sees
  // that another image sees too); with fewer it keeps its pose.
  int min_shared_points = 300;
  // Pyramid levels solved, coarsest first (scale 2^level); level 0 is the
  // full image.
  int levels = 5;
  double huber_gray = 8.0;  // gray levels (0-255)
  // Priors (1 sigma) pulling each pose towards its first-pass value: tight
  // for an image whose own alignment was accepted, loose for one kept
  // coarse (its pose is only a guess).
  double refined_sigma_deg = 0.5, refined_sigma_m = 0.1;
  double coarse_sigma_deg = 5.0, coarse_sigma_m = 0.3;
  // A pose moved farther than this from its first-pass value is refused.
  double max_move_deg = 6.0, max_move_m = 0.35;
  // An image's new pose is accepted only if its robust RMS photometric
  // residual at full resolution dropped by this fraction.
  double min_residual_gain = 0.03;
  // ... and only if it ends at most this many times the median residual of
  // the images holding their pose: a pose that found nothing to agree with
  // stays near the residual of unrelated texture, whatever it gained.
  double max_residual_ratio = 2.0;
  // ... and only if its gray correlates this well with the point values
  // (Pearson, at full resolution): a pose that matches nothing can still
  // lower its residual by fitting its exposure towards a flat image.
  // Measured on the synthetic street: frames placed within 0.11 deg reach
  // 0.984-1.000; frames aligned to refined neighbours that were themselves
  // 0.5-1.1 deg off (a map without intensity) 0.915-0.968, an image of
  // another place 0.40. Refusing is the safe failure: the frame stays coarse.
  double min_correlation = 0.97;
  // ... and only if it shares >= 20 points with this many other images in
  // the solve (the holding ones, unless every image moves): the colors of
  // one view pin a pose only along their overlap. Measured on the synthetic
  // street without intensity: frames placed with 3-15 such neighbours ended
  // 0.01-0.22 deg off, one with 2 at 0.71 deg, one with 1 at 1.26 deg; on
  // the small test street a frame with 2 ends 0.05 deg off.
  int min_neighbours = 2;
  // Rounds (without move_refined): the images accepted in one round hold
  // in the next, so chains of overlapping coarse images are reached.
  int rounds = 3;
  // A move below this (median image displacement, px) is not applied: the
  // colors would not change, and recoloring costs a scene job.
  double min_move_px = 0.3;
  // false: images whose own alignment was accepted hold their poses and
  // lend their colors; only the images kept coarse move. true: every pose
  // moves. Measured on the default synthetic bundle (all refined), moving
  // them all kept the median rotation error where it was (0.031 deg) and
  // doubled the stage's time, so by default they hold.
  bool move_refined = false;
  // Images refined on their own hold only while at least this fraction of
  // the session's images (with candidates) were. Below it the failure is
  // the session's (a map without intensity, say), the few accepted
  // alignments are suspect too, and every image moves as with move_refined.
  // Measured on the synthetic street with intensity stripped (3 of 40
  // refined on their own, two of them 0.5 deg / 28 cm and 1.1 deg off):
  // holding them, 18 frames were placed at 0.14-0.62 deg and the color error
  // went 25.5 -> 24.7; moving all, 33 at 0.01-0.22 deg and 25.5 -> 11.9.
  double hold_refined_fraction = 0.5;
  int max_iterations = 30;  // per level
  int threads = 1;
  void Validate() const;
};

struct JointImage {
  const Camera* camera = nullptr;
  Rigid3d world_from_camera;  // the first pass's pose, the start
  bool refined = false;       // its own alignment was accepted
  // 8-bit gray, camera->width x camera->height (one byte per pixel, rows
  // `step` bytes apart); not owned. Null data: the image takes no part.
  ImageView gray;
};

struct JointObservation {
  uint32_t point;  // index into the points
  uint16_t image;  // index into the images
};

struct JointImageOutcome {
  bool joined = false;    // enough shared points to take part
  bool accepted = false;  // the new pose replaces the first pass's
  Rigid3d world_from_camera;
  int shared_points = 0;  // observations of points another image sees too
  int neighbours = 0;     // images it shares >= 20 points with
  // Robust RMS difference (gray levels, full resolution) between the image
  // and the point values, at the first-pass poses and at the end.
  double residual_before = 0, residual_after = 0;
  double correlation = 0;  // of its gray with the point values, at the end
  double moved_deg = 0, moved_m = 0;
  double moved_px = 0;  // median image displacement of its observations
  std::string reason;   // why it was not accepted (empty when accepted)
};

struct JointResult {
  std::vector<JointImageOutcome> images;
  size_t points = 0, observations = 0;
  int iterations = 0;
  int rounds = 0;  // rounds that accepted an image
  double time_ms = 0;
};

// Solves the step. Observations of one point must name distinct images;
// points seen by fewer than two joined images are dropped.
JointResult SolveJointPhotometric(const std::vector<JointImage>& images,
                                  const std::vector<Eigen::Vector3d>& points,
                                  const std::vector<JointObservation>& observations,
                                  const JointPhotometricOptions& options);

}  // namespace limner
