// A development driver for the alignment: runs AlignImage on every image of
// a session bundle and, when the bundle has ground_truth/reference_poses.txt,
// reports each image's rotation / translation error and reprojection
// displacement before and after. Used by align_benchmark --bundle DIR.
#pragma once

#include <ostream>
#include <string>
#include <vector>

#include "engine/align/alignment.h"
#include "engine/align/road_markings.h"

namespace limner {

// The road-marking check (road_markings.h) of one image against its
// reference: the score at the start, the reference and the refined pose, and
// the rotation that scores best near the reference (translation held).
struct MarkingAudit {
  bool valid = false;  // a score at the reference (the rest is meaningful only then)
  bool start_valid = false, refined_valid = false;
  int ground_points = 0, points = 0;  // ground points selected, and of those in the image
  double ncc_start = 0, ncc_reference = 0, ncc_refined = 0, ncc_optimum = 0;
  double optimum_to_reference_deg = 0, optimum_to_refined_deg = 0;
  Eigen::Vector3d optimum_rot_cam_deg = Eigen::Vector3d::Zero();  // from the reference
};

struct AlignEvalRow {
  std::string name;
  AlignResult result;
  bool has_reference = false;
  double rot_before_deg = 0, rot_after_deg = 0;
  double trans_before_m = 0, trans_after_m = 0;
  double disp_before_px = 0, disp_after_px = 0;  // median pixel displacement of scene points
  Eigen::Vector3d error_rot_cam_deg = Eigen::Vector3d::Zero();  // refined vs reference
  MarkingAudit markings;                                        // when AlignEvalOptions::markings
  // Against another estimate of this image's pose (AlignEvalOptions::
  // compare_poses_path), e.g. one made from another scan of the same rig: the
  // median displacement on this scene from the refined pose to it, and from
  // it to the reference.
  bool has_compare = false;
  double rot_to_compare_deg = 0, disp_to_compare_px = 0;
  double compare_rot_to_reference_deg = 0, compare_disp_to_reference_px = 0;
};

struct AlignEvalOptions {
  AlignOptions align;
  double frustum_margin_px = 150;
  double max_range_m = 60;
  // Replace each coarse pose by the reference perturbed by this much (random
  // axis, fixed magnitude) when > 0: the "starts of 5 deg / 30 cm" test.
  double perturb_rotation_deg = 0, perturb_translation_m = 0;
  // When set (and no perturb_* is): the reference rotated in the camera
  // frame by roll (about the optical axis z), pitch (about x) and yaw (about
  // y), in degrees, composed R = Rz(roll) Rx(pitch) Ry(yaw), translation
  // unchanged: OpenCalib's "3/3/3 degrees" test start.
  bool rpy_start = false;
  double roll_deg = 0, pitch_deg = 0, yaw_deg = 0;
  int max_images = 0;  // 0 = all
  unsigned seed = 1;
  // When set: PNG overlays of LiDAR edges on image edges (and, with
  // markings, of the ground points at the reference and the refined pose).
  std::string debug_dir;
  bool markings = false;  // audit each image with the road-marking check
  MarkingOptions marking;
  // An image_poses.txt whose poses (matched by image name) each refined pose
  // is compared with; empty = none.
  std::string compare_poses_path;
};

std::vector<AlignEvalRow> EvaluateAlignmentOnBundle(const std::string& bundle_dir,
                                                    const AlignEvalOptions& options,
                                                    std::ostream* log);

}  // namespace limner
