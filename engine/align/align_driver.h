// A development driver for the alignment: runs AlignImage on every image of
// a session bundle and, when the bundle has ground_truth/reference_poses.txt,
// reports each image's rotation / translation error and reprojection
// displacement before and after. Used by align_benchmark --bundle DIR.
#pragma once

#include <ostream>
#include <string>
#include <vector>

#include "engine/align/alignment.h"

namespace limner {

struct AlignEvalRow {
  std::string name;
  AlignResult result;
  bool has_reference = false;
  double rot_before_deg = 0, rot_after_deg = 0;
  double trans_before_m = 0, trans_after_m = 0;
  double disp_before_px = 0, disp_after_px = 0;  // median pixel displacement of scene points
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
  std::string debug_dir;  // when set: PNG overlays of LiDAR edges on image edges
};

std::vector<AlignEvalRow> EvaluateAlignmentOnBundle(const std::string& bundle_dir,
                                                    const AlignEvalOptions& options,
                                                    std::ostream* log);

}  // namespace limner
