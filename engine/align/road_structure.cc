#include "engine/align/road_structure.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <sstream>
#include <unordered_map>

#include "engine/align/cell_key.h"
#include "engine/align/thin_evenly.h"
#include "engine/core/check.h"

namespace limner {

void RoadStructureOptions::Validate() const {
  LIMNER_CHECK(search_deg > 0 && grid_step_deg > 0 && grid_step_deg <= search_deg,
               "road search_deg and grid_step_deg must be > 0 with grid_step_deg <= search_deg, "
               "got "
                   << search_deg << ", " << grid_step_deg);
  LIMNER_CHECK(min_step_deg > 0 && min_step_deg < grid_step_deg,
               "road min_step_deg must be in (0, grid_step_deg), got " << min_step_deg);
  // Each evaluation projects every ground and pole point: bound the grid.
  const double n = 2 * std::floor(search_deg / grid_step_deg + 1e-9) + 1;
  LIMNER_CHECK(n * n * n <= 200000, "road grid of " << n << "^3 rotations is too large (search_deg "
                                                    << search_deg << ", grid_step_deg "
                                                    << grid_step_deg << "; at most 200000)");
  LIMNER_CHECK(polish_candidates >= 1,
               "road polish_candidates must be >= 1, got " << polish_candidates);
  LIMNER_CHECK(max_ground_points >= markings.min_points && max_pole_points >= 1,
               "road max_ground_points must be >= markings.min_points ("
                   << markings.min_points << ") and max_pole_points >= 1, got " << max_ground_points
                   << ", " << max_pole_points);
  LIMNER_CHECK(local_median_m >= 0 && pole_weight >= 0 && roll_weight >= 0 && roll_sigma_deg > 0,
               "road local_median_m, pole_weight, roll_weight must be >= 0 and roll_sigma_deg > 0, "
               "got "
                   << local_median_m << ", " << pole_weight << ", " << roll_weight << ", "
                   << roll_sigma_deg);
  LIMNER_CHECK(ground_tol_m > 0 && ground_tol_rel >= 0,
               "road ground_tol_m must be > 0 and ground_tol_rel >= 0, got " << ground_tol_m << ", "
                                                                             << ground_tol_rel);
  LIMNER_CHECK(min_paint_ncc >= -1 && min_paint_ncc <= 1,
               "road min_paint_ncc must be in [-1, 1], got " << min_paint_ncc);
  LIMNER_CHECK(min_gain >= 0 && min_margin >= 0 && distinct_deg > 0,
               "road min_gain, min_margin must be >= 0 and distinct_deg > 0, got "
                   << min_gain << ", " << min_margin << ", " << distinct_deg);
  markings.Validate();
  vertical.Validate();
}

namespace {

using Clock = std::chrono::steady_clock;

// Each ground point's intensity minus the median of the ground points in the
// 3x3 cells of `cell` around it: paint stays bright against its own asphalt
// whatever the surface and the range do to the raw values.
void SubtractLocalMedian(const Eigen::Vector3d& up, double cell, MarkingPoints* points) {
  if (cell <= 0 || points->size() == 0) return;
  const Eigen::Vector3d e1 = up.unitOrthogonal(), e2 = up.cross(e1);
  auto key = [&](const Eigen::Vector3d& p, int da, int db) {
    return CellKey(static_cast<int64_t>(std::floor(p.dot(e1) / cell)) + da,
                   static_cast<int64_t>(std::floor(p.dot(e2) / cell)) + db);
  };
  std::unordered_map<int64_t, std::vector<double>> cells;
  for (size_t i = 0; i < points->size(); ++i)
    cells[key(points->world[i], 0, 0)].push_back(points->intensity[i]);
  std::vector<double> out(points->size()), around;
  for (size_t i = 0; i < points->size(); ++i) {
    around.clear();
    for (int da = -1; da <= 1; ++da)
      for (int db = -1; db <= 1; ++db) {
        auto it = cells.find(key(points->world[i], da, db));
        if (it != cells.end()) around.insert(around.end(), it->second.begin(), it->second.end());
      }
    std::nth_element(around.begin(), around.begin() + around.size() / 2, around.end());
    out[i] = points->intensity[i] - around[around.size() / 2];
  }
  points->intensity.swap(out);
}

// The ground seen from `start`: its camera's up only seeds it. A start
// pitched down by a few degrees puts far ground above the "below the camera"
// limit (3 deg is 2.4 m at 45 m), so the plane is fitted to the near ground
// that passes, and the ground is then every point with an upward normal near
// that plane, refitted once with them all. Empty when the camera is not
// above the fitted plane.
MarkingPoints SelectGroundFrom(const Scene& scene, const Rigid3d& seed_pose,
                               const RoadStructureOptions& o, GroundPlane* plane) {
  MarkingPoints seed = SelectMarkingPoints(scene, seed_pose, o.markings);
  *plane = FitGroundPlane(seed.world, seed_pose.rotation * Eigen::Vector3d(0, -1, 0));
  if (seed.size() < 50) return MarkingPoints();
  MarkingPoints out;
  const Eigen::Vector3d& centre = seed_pose.translation;
  for (int round = 0; round < 2; ++round) {
    const Eigen::Vector3d up = plane->up;
    // Not above the plane (the fit found a wall or a roof): no ground.
    if (plane->Height(centre) < o.markings.below_m) return MarkingPoints();
    out = MarkingPoints();
    for (size_t i = 0; i < scene.size(); ++i) {
      if (!FacesUp(scene.normals[i], up, o.markings.up_cos)) continue;
      const Eigen::Vector3d p = scene.origin + scene.positions[i].cast<double>();
      const Eigen::Vector3d d = p - centre;
      const double range = (d - d.dot(up) * up).norm();
      if (std::fabs(plane->Height(p)) > o.ground_tol_m + o.ground_tol_rel * range) continue;
      out.world.push_back(p);
      out.intensity.push_back(scene.intensity[i]);
    }
    if (round == 0) *plane = FitGroundPlane(out.world, up);
  }
  return out;
}

// A rig may carry its camera upside down: when the start's up finds no
// ground, the opposite one is tried.
MarkingPoints SelectGround(const Scene& scene, const Rigid3d& start, const RoadStructureOptions& o,
                           GroundPlane* plane) {
  MarkingPoints ground = SelectGroundFrom(scene, start, o, plane);
  if (ground.size() >= static_cast<size_t>(o.markings.min_points)) return ground;
  GroundPlane flipped_plane;
  MarkingPoints flipped = SelectGroundFrom(
      scene, PerturbCameraPose(start, Eigen::Vector3d(0, 0, M_PI), Eigen::Vector3d::Zero()), o,
      &flipped_plane);
  if (flipped.size() <= ground.size()) return ground;
  *plane = flipped_plane;
  return flipped;
}

}  // namespace

RoadStructureResult AlignRoadStructure(const Scene& scene, const Camera& camera,
                                       const Rigid3d& start, const ImageView& image,
                                       const RoadStructureOptions& o) {
  o.Validate();
  const auto t0 = Clock::now();
  RoadStructureResult r;
  r.world_from_camera = start;
  auto finish = [&](const std::string& why) {
    r.reason = why;
    r.accepted = why.empty();
    if (!r.accepted) r.world_from_camera = start;
    r.time_ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
    return r;
  };

  if (scene.intensity.size() != scene.size() || scene.normals.size() != scene.size())
    return finish("the scene has no intensity or no normals");
  GroundPlane plane;
  MarkingPoints ground = SelectGround(scene, start, o, &plane);
  r.ground_points = static_cast<int>(ground.size());
  if (ground.size() < static_cast<size_t>(o.markings.min_points))
    return finish("too few ground points with intensity below the camera: " +
                  std::to_string(ground.size()));
  const Eigen::Vector3d up = plane.up;
  SubtractLocalMedian(up, o.local_median_m, &ground);
  ThinEvenly(&ground.world, o.max_ground_points);
  ThinEvenly(&ground.intensity, o.max_ground_points);
  std::vector<Eigen::Vector3d> poles = SelectPolePoints(scene, up, o.vertical);
  ThinEvenly(&poles, o.max_pole_points);
  r.pole_points = static_cast<int>(poles.size());

  const ImageVertical vertical = EstimateImageVertical(image, camera, o.vertical);
  r.vertical_segments = vertical.inliers;
  // Without it roll is free, and the paint and poles trade it against pitch.
  if (!vertical.valid)
    return finish("too few vertical line segments in the image to fix roll: " +
                  std::to_string(vertical.inliers));
  r.roll_image_deg = vertical.RollDeg();

  MarkingImage paint;
  paint.Build(image, o.markings);
  StripeImage stripes;
  stripes.Build(image, o.vertical);

  struct Eval {
    double score = -1e9, paint = 0, pole = 0;
    bool valid = false;
  };
  auto evaluate = [&](const Rigid3d& pose) {
    ++r.evaluations;
    Eval e;
    const MarkingScore m = ScoreMarkings(ground, camera, pose, paint, o.markings);
    if (!m.valid) return e;
    e.valid = true;
    e.paint = m.ncc;
    e.pole = poles.empty() ? 0.0 : stripes.ZScore(poles, camera, pose);
    // Image lines have no sign, so rolls 180 deg apart look the same.
    const double dr =
        std::remainder(PoseRollDeg(pose, up) - r.roll_image_deg, 180.0) / o.roll_sigma_deg;
    e.score = e.paint + o.pole_weight * e.pole - o.roll_weight * dr * dr / (1 + dr * dr / 9);
    return e;
  };
  const double k = M_PI / 180.0;
  auto at = [&](const Eigen::Vector3d& w_deg) {
    return PerturbCameraPose(start, w_deg * k, Eigen::Vector3d::Zero());
  };
  // A start that sees too little ground scores as an uncorrelated pose.
  const Eval at_start = evaluate(start);
  r.score_start = at_start.valid ? at_start.score : 0.0;

  struct Node {
    double score;
    Eigen::Vector3d w;
  };
  std::vector<Node> grid;
  const int n = static_cast<int>(std::floor(o.search_deg / o.grid_step_deg + 1e-9));
  for (int a = -n; a <= n; ++a)
    for (int b = -n; b <= n; ++b)
      for (int c = -n; c <= n; ++c) {
        const Eigen::Vector3d w(a * o.grid_step_deg, b * o.grid_step_deg, c * o.grid_step_deg);
        const Eval e = evaluate(at(w));
        if (e.valid) grid.push_back({e.score, w});
      }
  if (grid.empty()) return finish("no rotation in the search region sees enough ground");
  std::sort(grid.begin(), grid.end(),
            [](const Node& x, const Node& y) { return x.score > y.score; });

  // Compass polish of the best distinct grid maxima, all three axes.
  std::vector<Node> polished;
  std::vector<Eigen::Vector3d> picked;
  const double bound = 1.5 * o.search_deg;
  for (const Node& g : grid) {
    if (static_cast<int>(picked.size()) >= o.polish_candidates) break;
    bool far = true;
    for (const Eigen::Vector3d& q : picked)
      far &= (q - g.w).lpNorm<Eigen::Infinity>() > 1.5 * o.grid_step_deg;
    if (!far) continue;
    picked.push_back(g.w);
    Node best = g;
    for (double step = o.grid_step_deg / 2; step >= o.min_step_deg;) {
      bool moved = false;
      for (int axis = 0; axis < 3; ++axis)
        for (int sign = -1; sign <= 1; sign += 2) {
          Eigen::Vector3d w = best.w;
          w[axis] += sign * step;
          if (w.lpNorm<Eigen::Infinity>() > bound) continue;
          const Eval e = evaluate(at(w));
          if (e.valid && e.score > best.score) best = {e.score, w}, moved = true;
        }
      if (!moved) step /= 2;
    }
    polished.push_back(best);
  }
  std::sort(polished.begin(), polished.end(),
            [](const Node& x, const Node& y) { return x.score > y.score; });
  const Node& win = polished[0];
  r.world_from_camera = at(win.w);
  r.score = win.score;
  const Eval final_eval = evaluate(r.world_from_camera);
  r.paint_ncc = final_eval.paint;
  r.pole_z = final_eval.pole;
  r.roll_pose_deg = PoseRollDeg(r.world_from_camera, up);
  // The best distinct basin: polished maxima and grid nodes (a grid node is
  // a lower bound of its basin's peak) beyond distinct_deg of the winner.
  for (const Node& p : polished)
    if (RotationDistanceDeg(at(p.w).rotation, r.world_from_camera.rotation) > o.distinct_deg)
      r.runner_up = std::max(r.runner_up, p.score);
  for (const Node& g : grid)
    if (g.score > r.runner_up &&
        RotationDistanceDeg(at(g.w).rotation, r.world_from_camera.rotation) > o.distinct_deg)
      r.runner_up = g.score;

  std::ostringstream why;
  if (win.w.lpNorm<Eigen::Infinity>() > o.search_deg) {
    why << "road optimum beyond the search region: " << win.w.lpNorm<Eigen::Infinity>()
        << " deg on one axis (search_deg " << o.search_deg << ")";
  } else if (!(r.paint_ncc >= o.min_paint_ncc)) {
    why << "road paint correlates too weakly: ncc " << r.paint_ncc << " < " << o.min_paint_ncc;
  } else if (!(r.score - r.score_start >= o.min_gain)) {
    why << "road score did not improve enough: " << r.score_start << " -> " << r.score << " (< "
        << o.min_gain << ")";
  } else if (!(r.score - r.runner_up >= o.min_margin)) {
    why << "road score ambiguous: " << r.score << " against " << r.runner_up
        << " in another basin (margin < " << o.min_margin << ")";
  }
  return finish(why.str());
}

}  // namespace limner
