// Road-structure alignment: the fallback for street images whose LiDAR
// edges and photometric score cannot place the camera (a single sparse scan
// whose edges fall on moving vehicles and tree crowns, as OpenCalib ours1).
//
// It scores a rotation by what a street offers both sensors regardless:
//  - the paint: the NCC of the ground points' LiDAR intensity (minus the
//    median of the ground around them, so that asphalt patches and range
//    trends cancel) with the image's white top-hat (road_markings.h);
//  - the poles and trunks: the image's vertical-stripe response at the
//    LiDAR pole points (vertical_structure.h), weighted by pole_weight per
//    standard deviation;
//  - the roll: the image's vertical vanishing direction against the world
//    vertical (the ground plane's normal) at the pose, a robust penalty of
//    roll_weight per (roll_sigma_deg)^2 (capped at 9x): paint ahead of the
//    camera barely constrains roll, and without this term the other two
//    trade it against pitch (0.8 deg on ours1).
// A grid over rotation around the start (translation held), the best
// distinct maxima polished by a compass search, and a guard: the winner must
// clearly beat the start and every distinct basin.
#pragma once

#include <string>

#include "engine/align/road_markings.h"
#include "engine/align/vertical_structure.h"
#include "engine/color/scene.h"
#include "engine/core/camera.h"
#include "engine/core/image_view.h"
#include "engine/core/rigid3.h"

namespace limner {

struct RoadStructureOptions {
  double search_deg = 6.0;  // grid half-width per axis (camera frame)
  double grid_step_deg = 1.0;
  double min_step_deg = 0.01;   // the polish stops at this step
  int polish_candidates = 4;    // distinct grid maxima polished
  double local_median_m = 1.0;  // ground intensity minus the median within ~1.5x this
  // The ground: points with an upward normal (markings.up_cos) within
  // ground_tol_m + ground_tol_rel * distance of the plane fitted to the
  // ground that the start's camera sees below it (markings.below_m).
  double ground_tol_m = 0.3, ground_tol_rel = 0.01;
  // Evenly thinned to at most these many (each evaluation projects them all).
  int max_ground_points = 10000, max_pole_points = 3000;
  double pole_weight = 0.1;
  double roll_weight = 0.02, roll_sigma_deg = 0.3;
  // Guard. A basin counts as distinct beyond distinct_deg from the winner.
  double min_paint_ncc = 0.2;
  double min_gain = 0.05;  // over the score at the start
  // Over the best distinct basin. Measured: real street images win by
  // 0.17-0.27 (OpenCalib ours1 from 3/3/3 and eight random 5 deg starts,
  // ours2 from ten 1 deg starts); a synthetic frame whose start was 30 cm
  // off, so that no rotation fits, found a pose 8.7 deg away winning by 0.032.
  double min_margin = 0.08;
  double distinct_deg = 1.5;
  MarkingOptions markings;
  VerticalOptions vertical;
  void Validate() const;
};

struct RoadStructureResult {
  bool accepted = false;
  std::string reason;  // why not, when not accepted
  Rigid3d world_from_camera;
  double score_start = 0, score = 0, runner_up = -1;
  double paint_ncc = 0, pole_z = 0;
  double roll_image_deg = 0, roll_pose_deg = 0;  // the roll prior and the result's roll
  int ground_points = 0, pole_points = 0, vertical_segments = 0;
  int evaluations = 0;
  double time_ms = 0;
};

RoadStructureResult AlignRoadStructure(const Scene& scene, const Camera& camera,
                                       const Rigid3d& start, const ImageView& image,
                                       const RoadStructureOptions& options);

}  // namespace limner
