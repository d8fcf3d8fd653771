#include "engine/align/joint_photometric.h"

#include <ceres/ceres.h>
#include <ceres/cubic_interpolation.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <functional>
#include <map>
#include <memory>
#include <opencv2/imgproc.hpp>

#include "engine/core/check.h"
#include "engine/core/clock.h"
#include "engine/core/stats.h"

namespace limner {

void JointPhotometricOptions::Validate() const {
  LIMNER_CHECK(samples_per_image >= 10, "joint: samples_per_image must be >= 10");
  LIMNER_CHECK(min_shared_points >= 1, "joint: min_shared_points must be >= 1");
  LIMNER_CHECK(levels >= 1 && levels <= 6, "joint: levels must be in [1, 6], got " << levels);
  LIMNER_CHECK(huber_gray > 0, "joint: huber_gray must be > 0");
  LIMNER_CHECK(
      refined_sigma_deg > 0 && refined_sigma_m > 0 && coarse_sigma_deg > 0 && coarse_sigma_m > 0,
      "joint: prior sigmas must be > 0");
  LIMNER_CHECK(max_move_deg > 0 && max_move_m > 0, "joint: move bounds must be > 0");
  LIMNER_CHECK(min_residual_gain >= 0 && min_residual_gain < 1,
               "joint: min_residual_gain must be in [0, 1)");
  LIMNER_CHECK(min_move_px >= 0, "joint: min_move_px must be >= 0");
  LIMNER_CHECK(max_iterations >= 1, "joint: max_iterations must be >= 1");
  LIMNER_CHECK(max_residual_ratio > 0, "joint: max_residual_ratio must be > 0");
  LIMNER_CHECK(rounds >= 1, "joint: rounds must be >= 1");
  LIMNER_CHECK(min_correlation >= -1 && min_correlation <= 1,
               "joint: min_correlation must be in [-1, 1]");
  LIMNER_CHECK(threads >= 1, "joint: threads must be >= 1");
  LIMNER_CHECK(min_neighbours >= 1, "joint: min_neighbours must be >= 1");
  LIMNER_CHECK(hold_refined_fraction >= 0 && hold_refined_fraction <= 1,
               "joint: hold_refined_fraction must be in [0, 1], got " << hold_refined_fraction);
}

namespace {

using Grid = ceres::Grid2D<uint8_t, 1>;
using Interpolator = ceres::BiCubicInterpolator<Grid>;

// One pyramid level of one image, sampled bicubically (continuous in the
// pixel position, so the residual is differentiable in the pose).
struct LevelImage {
  cv::Mat pixels;  // CV_8UC1
  int scale = 1;
  std::unique_ptr<Grid> grid;
  std::unique_ptr<Interpolator> interpolator;

  void Build(const cv::Mat& level_pixels, int level_scale) {
    pixels = level_pixels;
    scale = level_scale;
    grid = std::make_unique<Grid>(pixels.ptr<uint8_t>(), 0, pixels.rows, 0, pixels.cols);
    interpolator = std::make_unique<Interpolator>(*grid);
  }
};

// Image `level` of a gray image: the full image lightly smoothed (bicubic
// sampling of raw sensor noise is noisy in its derivatives), then pyrDown.
cv::Mat PyramidLevel(const ImageView& view, int level) {
  const cv::Mat gray(view.height, view.width, CV_8UC1, const_cast<uint8_t*>(view.data), view.step);
  cv::Mat out;
  cv::GaussianBlur(gray, out, cv::Size(0, 0), 0.8);
  for (int l = 0; l < level; ++l) cv::pyrDown(out, out);
  return out;
}

// A pose as the camera's rotation and centre in the problem's local frame
// (world minus origin): p_cam = q (p_local - c), q in Eigen's storage order
// x y z w. Centre, not translation: a rotation then turns about the camera,
// so holding c holds the camera where it is.
struct PoseBlock {
  double q[4];
  double c[3];
};

PoseBlock ToBlock(const Rigid3d& world_from_camera, const Eigen::Vector3d& origin) {
  const Eigen::Quaterniond q = world_from_camera.rotation.conjugate().normalized();
  const Eigen::Vector3d c = world_from_camera.translation - origin;
  PoseBlock b;
  b.q[0] = q.x(), b.q[1] = q.y(), b.q[2] = q.z(), b.q[3] = q.w();
  b.c[0] = c.x(), b.c[1] = c.y(), b.c[2] = c.z();
  return b;
}

Rigid3d FromBlock(const PoseBlock& b, const Eigen::Vector3d& origin) {
  const Eigen::Quaterniond q = Eigen::Quaterniond(b.q[3], b.q[0], b.q[1], b.q[2]).normalized();
  return Rigid3d(q.conjugate(), Eigen::Vector3d(b.c[0], b.c[1], b.c[2]) + origin);
}

struct PhotometricCost {
  PhotometricCost(const Interpolator* interpolator, const Camera* camera, const Eigen::Vector3d& x,
                  int scale, int width, int height, double off_image)
      : interpolator(interpolator),
        camera(camera),
        x(x),
        inv_scale(1.0 / scale),
        width(width),
        height(height),
        off_image(off_image) {}

  template <typename T>
  bool operator()(const T* q, const T* c, const T* ab, const T* value, T* r) const {
    const Eigen::Quaternion<T> Q(q[3], q[0], q[1], q[2]);
    const Eigen::Matrix<T, 3, 1> p = Q * (x.cast<T>() - Eigen::Matrix<T, 3, 1>(c[0], c[1], c[2]));
    // Off the image (or behind the camera) the sample means nothing: a
    // constant residual neither pulls nor pushes, and it is a bad one, so
    // pushing points out of the picture never pays.
    T uv[2];
    if (!camera->Project(p.data(), uv)) {
      r[0] = T(off_image);
      return true;
    }
    // pyrDown centres level pixel i on pixel 2i of the level below.
    const T col = uv[0] * T(inv_scale);
    const T row = uv[1] * T(inv_scale);
    if (!(col > T(1) && row > T(1) && col < T(width - 2) && row < T(height - 2))) {
      r[0] = T(off_image);
      return true;
    }
    T f;
    interpolator->Evaluate(row, col, &f);
    r[0] = ab[0] * f + ab[1] - value[0];
    return true;
  }

  const Interpolator* interpolator;
  const Camera* camera;
  Eigen::Vector3d x;
  double inv_scale;
  int width, height;
  double off_image;
};

// Keeps a pose near its first-pass value: rotation (small-angle vector of
// the relative rotation) and camera centre, each over its sigma.
struct PosePriorCost {
  PosePriorCost(const PoseBlock& start, double sigma_rad, double sigma_m)
      : w_rot(1.0 / sigma_rad), w_pos(1.0 / sigma_m) {
    q0 = Eigen::Quaterniond(start.q[3], start.q[0], start.q[1], start.q[2]);
    c0 = Eigen::Vector3d(start.c[0], start.c[1], start.c[2]);
  }

  template <typename T>
  bool operator()(const T* q, const T* c, T* r) const {
    const Eigen::Quaternion<T> Q(q[3], q[0], q[1], q[2]);
    const Eigen::Quaternion<T> d = Q * q0.conjugate().cast<T>();
    const T sign = d.w() < T(0) ? T(-1) : T(1);
    for (int k = 0; k < 3; ++k) {
      r[k] = T(2 * w_rot) * sign * d.vec()[k];
      r[3 + k] = T(w_pos) * (c[k] - T(c0[k]));
    }
    return true;
  }

  Eigen::Quaterniond q0;
  Eigen::Vector3d c0;
  double w_rot, w_pos;
};

// Weak prior on the affine exposure: fixes the gauge (all gains and point
// values may otherwise scale together).
struct ExposurePriorCost {
  template <typename T>
  bool operator()(const T* ab, T* r) const {
    r[0] = (ab[0] - T(1)) / T(0.3);
    r[1] = ab[1] / T(30);
    return true;
  }
};

// The residual of one observation at a pose, on a level (scalar path).
bool Sample(const LevelImage& level, const Camera& camera, const PoseBlock& pose,
            const Eigen::Vector3d& x, double* value) {
  const Eigen::Quaterniond Q(pose.q[3], pose.q[0], pose.q[1], pose.q[2]);
  const Eigen::Vector3d p = Q * (x - Eigen::Vector3d(pose.c[0], pose.c[1], pose.c[2]));
  double uv[2];
  if (!camera.Project(p.data(), uv)) return false;
  const double col = uv[0] / level.scale, row = uv[1] / level.scale;
  if (!(col > 1 && row > 1 && col < level.pixels.cols - 2 && row < level.pixels.rows - 2))
    return false;
  level.interpolator->Evaluate(row, col, value);
  return true;
}

double Displacement(const Camera& camera, const PoseBlock& a, const PoseBlock& b,
                    const Eigen::Vector3d& x) {
  auto project = [&](const PoseBlock& pose, double* uv) {
    const Eigen::Quaterniond Q(pose.q[3], pose.q[0], pose.q[1], pose.q[2]);
    const Eigen::Vector3d p = Q * (x - Eigen::Vector3d(pose.c[0], pose.c[1], pose.c[2]));
    return camera.Project(p.data(), uv);
  };
  double ua[2], ub[2];
  if (!project(a, ua) || !project(b, ub)) return -1;
  return std::hypot(ua[0] - ub[0], ua[1] - ub[1]);
}

// One round: the images not yet refined move against the others.
JointResult SolveRound(const std::vector<JointImage>& images,
                       const std::vector<Eigen::Vector3d>& points,
                       const std::vector<JointObservation>& obs,
                       const JointPhotometricOptions& options) {
  const auto t0 = std::chrono::steady_clock::now();
  const size_t n_images = images.size();
  JointResult result;
  result.images.resize(n_images);
  for (size_t i = 0; i < n_images; ++i)
    result.images[i].world_from_camera = images[i].world_from_camera;

  // Which images join: enough points shared with other images, some of them
  // with an image whose own alignment was accepted (two coarse images alone
  // could agree on a wrong pose). Then points need two joined observers.
  std::vector<char> joined(n_images, 0);
  {
    std::vector<int> shared(n_images, 0), with_refined(n_images, 0);
    for (size_t b = 0; b < obs.size();) {
      size_t e = b;
      while (e < obs.size() && obs[e].point == obs[b].point) ++e;
      if (e - b >= 2) {
        int refined = 0;
        for (size_t k = b; k < e; ++k) refined += images[obs[k].image].refined;
        for (size_t k = b; k < e; ++k) {
          ++shared[obs[k].image];
          if (refined - images[obs[k].image].refined > 0) ++with_refined[obs[k].image];
        }
      }
      b = e;
    }
    for (size_t i = 0; i < n_images; ++i) {
      JointImageOutcome& out = result.images[i];
      out.shared_points = shared[i];
      const bool holds = !options.move_refined && images[i].refined;
      if (images[i].gray.data == nullptr)
        out.reason =
            "no gray given (the stage reads only images that share a point with a moving one)";
      else if (shared[i] < (holds ? 1 : options.min_shared_points))
        // A moving image needs that many to be fitted; a holding one lends
        // whatever it shares (the neighbour count guards the moving ones).
        out.reason = "shares " + std::to_string(shared[i]) + " points with other images (needs " +
                     std::to_string(holds ? 1 : options.min_shared_points) + ")";
      else if (!holds && !options.move_refined && with_refined[i] < options.min_shared_points / 3)
        // A moving image needs anchors; a holding one is an anchor. When
        // every image moves, the shared points themselves hold them (two
        // views of fixed 3D points agree in color only near their poses).
        out.reason = "shares too few points with refined images";
      else
        joined[i] = 1;
    }
  }
  // Images whose pose is solved for; the others (refined ones, unless
  // move_refined) hold theirs and lend their colors. Only points a free
  // image sees tell anything about a free pose.
  std::vector<char> free(n_images, 0);
  for (size_t i = 0; i < n_images; ++i)
    free[i] = joined[i] && (options.move_refined || !images[i].refined);
  std::vector<std::vector<JointObservation>> tracks;
  for (size_t b = 0; b < obs.size();) {
    size_t e = b;
    while (e < obs.size() && obs[e].point == obs[b].point) ++e;
    std::vector<JointObservation> track;
    bool any_free = false;
    for (size_t k = b; k < e; ++k)
      if (joined[obs[k].image]) track.push_back(obs[k]), any_free |= free[obs[k].image] != 0;
    if (track.size() < 2 || !any_free) {
      b = e;
      continue;
    }
    if (options.move_refined) {
      tracks.push_back(std::move(track));
    } else {
      // One track per moving observer, with the holding ones: each moving
      // image is fitted to the colors of images that hold, never to another
      // moving one (two coarse images alone could agree on a wrong pose).
      std::vector<JointObservation> held;
      for (const JointObservation& o : track)
        if (!free[o.image]) held.push_back(o);
      if (!held.empty())
        for (const JointObservation& o : track)
          if (free[o.image]) {
            tracks.push_back(held);
            tracks.back().push_back(o);
          }
    }
    b = e;
  }
  {
    std::vector<char> seen(n_images, 0);
    for (const auto& track : tracks)
      for (const JointObservation& o : track) seen[o.image] = 1;
    for (size_t i = 0; i < n_images; ++i)
      if (joined[i] && !seen[i]) {
        joined[i] = free[i] = 0;
        result.images[i].reason = "sees no point a moving image sees";
      }
  }
  // Neighbours: images sharing >= 20 points.
  {
    std::map<std::pair<uint16_t, uint16_t>, int> shared;
    for (const auto& track : tracks)
      for (const auto& a : track)
        for (const auto& b : track)
          if (a.image < b.image) ++shared[{a.image, b.image}];
    for (const auto& [pair, n] : shared)
      if (n >= 20) ++result.images[pair.first].neighbours, ++result.images[pair.second].neighbours;
  }
  for (const auto& track : tracks) result.observations += track.size();
  result.points = tracks.size();
  if (tracks.empty()) {
    for (size_t i = 0; i < n_images; ++i)
      if (joined[i]) result.images[i].joined = false, result.images[i].reason = "no shared points";
    result.time_ms = MsSince(t0);
    return result;
  }

  // Local frame: positions relative to the mean point (maps are in UTM).
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  for (const auto& track : tracks) origin += points[track[0].point];
  origin /= static_cast<double>(tracks.size());
  std::vector<Eigen::Vector3d> local(tracks.size());
  for (size_t p = 0; p < tracks.size(); ++p) local[p] = points[tracks[p][0].point] - origin;

  std::vector<PoseBlock> start(n_images), pose(n_images);
  std::vector<std::array<double, 2>> exposure(n_images, {1.0, 0.0});
  for (size_t i = 0; i < n_images; ++i)
    start[i] = pose[i] = ToBlock(images[i].world_from_camera, origin);
  std::vector<double> value(tracks.size(), 0);
  // Exposure anchors: in each group of images linked through shared points
  // (a rig's cameras facing apart share none), the refined one with the
  // most observations keeps its exposure; the others' are fitted relative to it.
  std::vector<char> anchor(n_images, 0);
  {
    std::vector<size_t> parent(n_images), n(n_images, 0);
    for (size_t i = 0; i < n_images; ++i) parent[i] = i;
    std::function<size_t(size_t)> find = [&](size_t i) {
      return parent[i] == i ? i : parent[i] = find(parent[i]);
    };
    for (const auto& track : tracks) {
      for (const JointObservation& o : track) {
        ++n[o.image];
        parent[find(o.image)] = find(track[0].image);
      }
    }
    // A refined image before a coarse one: a coarse image's samples start
    // misplaced, and its exposure would be fitted to the wrong texture.
    auto better = [&](size_t a, size_t b) {
      return images[a].refined != images[b].refined ? images[a].refined : n[a] > n[b];
    };
    std::map<size_t, size_t> best;  // group root -> image
    for (size_t i = 0; i < n_images; ++i) {
      if (!joined[i]) continue;
      auto it = best.find(find(i));
      if (it == best.end() || better(i, it->second)) best[find(i)] = i;
    }
    for (const auto& [root, i] : best) anchor[i] = 1;
  }

  std::vector<LevelImage> level_images(n_images);
  auto build_level = [&](int level) {
    for (size_t i = 0; i < n_images; ++i)
      if (joined[i]) level_images[i].Build(PyramidLevel(images[i].gray, level), 1 << level);
  };
  // Each point's value: the mean of its observations at the current poses.
  // held_only: from the images holding their pose where a point has any
  // (a moving image's sample is misplaced before the coarsest solve).
  auto init_values = [&](bool held_only) {
    for (size_t p = 0; p < tracks.size(); ++p) {
      double sum = 0;
      int n = 0;
      bool any_held = false;
      for (const JointObservation& o : tracks[p]) any_held |= !free[o.image];
      for (const JointObservation& o : tracks[p]) {
        if (held_only && any_held && free[o.image]) continue;
        double f;
        if (!Sample(level_images[o.image], *images[o.image].camera, pose[o.image], local[p], &f))
          continue;
        sum += exposure[o.image][0] * f + exposure[o.image][1];
        ++n;
      }
      value[p] = n > 0 ? sum / n : 128.0;
    }
  };
  // Robust RMS residual per image on the current level (residuals clipped at
  // four Huber widths, so one occluded point does not dominate).
  auto residuals = [&]() {
    std::vector<double> sum(n_images, 0);
    std::vector<int> n(n_images, 0);
    const double clip = 4 * options.huber_gray;
    for (size_t p = 0; p < tracks.size(); ++p)
      for (const JointObservation& o : tracks[p]) {
        // A sample off the image counts as the worst (as in the solve).
        double f, r = clip;
        if (Sample(level_images[o.image], *images[o.image].camera, pose[o.image], local[p], &f))
          r = std::min(clip, std::abs(exposure[o.image][0] * f + exposure[o.image][1] - value[p]));
        sum[o.image] += r * r;
        ++n[o.image];
      }
    std::vector<double> rms(n_images, 0);
    for (size_t i = 0; i < n_images; ++i) rms[i] = n[i] > 0 ? std::sqrt(sum[i] / n[i]) : 0;
    return rms;
  };
  // Pearson correlation per image between its samples and the point
  // values: invariant to the exposure, so a gain fitted down towards a flat
  // image (which lowers the residual of a pose that matches nothing) does
  // not help it.
  auto correlations = [&]() {
    std::vector<double> sf(n_images, 0), sv(n_images, 0), sff(n_images, 0), svv(n_images, 0),
        sfv(n_images, 0), n(n_images, 0);
    for (size_t p = 0; p < tracks.size(); ++p)
      for (const JointObservation& o : tracks[p]) {
        double f;
        if (!Sample(level_images[o.image], *images[o.image].camera, pose[o.image], local[p], &f))
          continue;
        const double v = value[p];
        sf[o.image] += f, sv[o.image] += v, sff[o.image] += f * f, svv[o.image] += v * v;
        sfv[o.image] += f * v, n[o.image] += 1;
      }
    std::vector<double> rho(n_images, 0);
    for (size_t i = 0; i < n_images; ++i) {
      if (n[i] < 2) continue;
      const double cov = sfv[i] - sf[i] * sv[i] / n[i];
      const double vf = sff[i] - sf[i] * sf[i] / n[i], vv = svv[i] - sv[i] * sv[i] / n[i];
      rho[i] = vf > 0 && vv > 0 ? cov / std::sqrt(vf * vv) : 0;
    }
    return rho;
  };
  // rotation_only: the camera centres hold too (the coarse levels).
  bool rotation_only = false;
  auto solve = [&](bool poses_fixed) {
    ceres::Problem::Options problem_options;
    problem_options.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
    ceres::Problem problem(problem_options);
    ceres::EigenQuaternionManifold quaternion_manifold;
    auto* ordering = new ceres::ParameterBlockOrdering;
    for (size_t p = 0; p < tracks.size(); ++p) {
      for (const JointObservation& o : tracks[p]) {
        const LevelImage& li = level_images[o.image];
        auto* cost = new ceres::AutoDiffCostFunction<PhotometricCost, 1, 4, 3, 2, 1>(
            new PhotometricCost(li.interpolator.get(), images[o.image].camera, local[p], li.scale,
                                li.pixels.cols, li.pixels.rows, 4 * options.huber_gray));
        problem.AddResidualBlock(cost, new ceres::HuberLoss(options.huber_gray), pose[o.image].q,
                                 pose[o.image].c, exposure[o.image].data(), &value[p]);
      }
      ordering->AddElementToGroup(&value[p], 0);
    }
    for (size_t i = 0; i < n_images; ++i) {
      if (!joined[i]) continue;
      problem.SetManifold(pose[i].q, &quaternion_manifold);
      ordering->AddElementToGroup(pose[i].q, 1);
      ordering->AddElementToGroup(pose[i].c, 1);
      ordering->AddElementToGroup(exposure[i].data(), 1);
      problem.AddResidualBlock(
          new ceres::AutoDiffCostFunction<ExposurePriorCost, 2, 2>(new ExposurePriorCost), nullptr,
          exposure[i].data());
      if (!free[i]) {
        problem.SetParameterBlockConstant(pose[i].q);
        problem.SetParameterBlockConstant(pose[i].c);
        if (poses_fixed && anchor[i]) problem.SetParameterBlockConstant(exposure[i].data());
        if (!poses_fixed) problem.SetParameterBlockConstant(exposure[i].data());
        continue;
      }
      const bool refined = images[i].refined;
      const double sigma_rad =
          (refined ? options.refined_sigma_deg : options.coarse_sigma_deg) * M_PI / 180.0;
      const double sigma_m = refined ? options.refined_sigma_m : options.coarse_sigma_m;
      problem.AddResidualBlock(new ceres::AutoDiffCostFunction<PosePriorCost, 6, 4, 3>(
                                   new PosePriorCost(start[i], sigma_rad, sigma_m)),
                               nullptr, pose[i].q, pose[i].c);
      // Exposures are fitted with the poses held, then held with them free:
      // fitted together, every gain could shrink towards zero with the
      // point values (a zero residual), which no weak prior stops. One
      // image's exposure per linked group fixes the gauge.
      if (poses_fixed) {
        problem.SetParameterBlockConstant(pose[i].q);
        problem.SetParameterBlockConstant(pose[i].c);
        if (anchor[i]) problem.SetParameterBlockConstant(exposure[i].data());
      } else {
        problem.SetParameterBlockConstant(exposure[i].data());
        if (rotation_only) problem.SetParameterBlockConstant(pose[i].c);
      }
    }
    ceres::Solver::Options so;
    so.linear_solver_type = ceres::SPARSE_SCHUR;
    if (!ceres::IsSparseLinearAlgebraLibraryTypeAvailable(ceres::SUITE_SPARSE) &&
        !ceres::IsSparseLinearAlgebraLibraryTypeAvailable(ceres::EIGEN_SPARSE))
      so.linear_solver_type = ceres::DENSE_SCHUR;
    so.linear_solver_ordering.reset(ordering);
    so.max_num_iterations = poses_fixed ? 10 : options.max_iterations;
    // One thread: Ceres' multi-threaded evaluation sums in a different order
    // from run to run, and with the coarse function_tolerance below that
    // moved a rerun's poses by more than the 1e-6 deg a resumed session
    // accepts (issue 17: the default bundle with 4 dark frames, 2 of 3
    // spills recolored and different colored.ply bytes on a rerun).
    so.num_threads = 1;
    so.logging_type = ceres::SILENT;
    // The sub-pixel end of the fit is decided on the full level; the
    // coarse ones only need to bring the poses into its basin.
    so.function_tolerance = 1e-4;
    ceres::Solver::Summary summary;
    ceres::Solve(so, &problem, &summary);
    result.iterations += static_cast<int>(summary.iterations.size());
  };

  auto fit_exposures = [&]() {
    solve(/*poses_fixed=*/true);
    // A gain this far off is a fit gone wrong, not an exposure.
    for (auto& e : exposure)
      if (!(e[0] > 0.05 && e[0] < 20.0)) e = {1.0, 0.0};
  };
  // A moving image's exposure fitted at its start is fitted to misplaced
  // texture; it starts from matching the mean and spread of its samples to
  // those of the values the holding images give its points (statistics a
  // misplacement of a few degrees hardly changes; an underexposed frame
  // needs a gain of several), and is fitted once the coarsest level placed
  // the image.
  auto match_exposures = [&]() {
    std::vector<double> sf(n_images, 0), sff(n_images, 0), sv(n_images, 0), svv(n_images, 0),
        n(n_images, 0);
    for (size_t p = 0; p < tracks.size(); ++p)
      for (const JointObservation& o : tracks[p]) {
        double f;
        if (!free[o.image] ||
            !Sample(level_images[o.image], *images[o.image].camera, pose[o.image], local[p], &f))
          continue;
        sf[o.image] += f, sff[o.image] += f * f, n[o.image] += 1;
        sv[o.image] += value[p], svv[o.image] += value[p] * value[p];
      }
    for (size_t i = 0; i < n_images; ++i) {
      if (!free[i] || n[i] < 10) continue;
      const double mf = sf[i] / n[i], mv = sv[i] / n[i];
      const double df = std::sqrt(std::max(0.0, sff[i] / n[i] - mf * mf));
      const double dv = std::sqrt(std::max(0.0, svv[i] / n[i] - mv * mv));
      const double a = df > 1e-3 ? std::clamp(dv / df, 0.05, 20.0) : 1.0;
      exposure[i] = {a, mv - a * mf};
    }
  };
  // The residuals before: full resolution, the first-pass poses, exposures
  // and point values fitted to them.
  build_level(0);
  init_values(/*held_only=*/true);
  match_exposures();
  fit_exposures();
  const std::vector<double> before = residuals();
  // Coarse to fine, alternating the exposures (poses held) and the poses
  // (exposures held); the point values restart from the observations' mean
  // on each level (blur changes them) and are fitted in both.
  // The coarsest level keeps >= 64 px across (smaller images have too few
  // pixels for the blurred texture to pin a rotation).
  int coarsest = options.levels - 1;
  for (size_t i = 0; i < n_images; ++i)
    if (joined[i])
      while (coarsest > 0 && (images[i].camera->width >> coarsest) < 64) --coarsest;
  for (int level = coarsest; level >= 0; --level) {
    build_level(level);
    if (level == coarsest) {
      init_values(/*held_only=*/true);
      match_exposures();
    } else {
      init_values(/*held_only=*/false);
      fit_exposures();
    }
    // On the blurred levels a start's translation error is absorbed by
    // rotation (the scene is far against the shift), and a free centre
    // trades against rotation along the depth ambiguity; the centres move
    // from the second-finest level on, starting in the right basin.
    rotation_only = level >= 2;
    solve(/*poses_fixed=*/false);
  }
  fit_exposures();
  const std::vector<double> after = residuals();
  const std::vector<double> rho = correlations();

  // What a well placed image's residual is here (it depends on the
  // texture and the noise): the holding images' median, else the moving ones'.
  double typical = 0;
  {
    // (Holding images that lend only a few points fit their exposure to
    // them almost exactly: they do not say what a well placed image reaches.)
    std::vector<double> held, held_few, moving;
    for (size_t i = 0; i < n_images; ++i) {
      if (!joined[i]) continue;
      if (free[i])
        moving.push_back(after[i]);
      else
        (result.images[i].shared_points >= options.min_shared_points ? held : held_few)
            .push_back(after[i]);
    }
    typical = UpperMedian(!held.empty() ? held : !held_few.empty() ? held_few : moving);
  }
  for (size_t i = 0; i < n_images; ++i) {
    JointImageOutcome& out = result.images[i];
    if (!joined[i]) continue;
    out.joined = true;
    if (!free[i]) {
      out.reason = "refined: holds its pose";
      continue;
    }
    out.residual_before = before[i];
    out.residual_after = after[i];
    out.correlation = rho[i];
    const Rigid3d moved = FromBlock(pose[i], origin);
    out.moved_deg =
        Eigen::AngleAxisd(moved.rotation.inverse() * images[i].world_from_camera.rotation).angle() *
        180.0 / M_PI;
    out.moved_m = (moved.translation - images[i].world_from_camera.translation).norm();
    std::vector<double> d;
    for (size_t p = 0; p < tracks.size(); ++p)
      for (const JointObservation& o : tracks[p])
        if (o.image == i) {
          const double v = Displacement(*images[i].camera, start[i], pose[i], local[p]);
          if (v >= 0) d.push_back(v);
        }
    out.moved_px = UpperMedian(std::move(d));
    if (out.moved_deg > options.max_move_deg || out.moved_m > options.max_move_m) {
      out.reason = "moved beyond the bounds";
    } else if (out.neighbours < options.min_neighbours) {
      out.reason = "agrees with " + std::to_string(out.neighbours) + " other image(s) (needs " +
                   std::to_string(options.min_neighbours) + ")";
    } else if (!(after[i] <= (1 - options.min_residual_gain) * before[i])) {
      out.reason = "photometric residual did not drop enough";
    } else if (!(rho[i] >= options.min_correlation)) {
      out.reason = "its gray correlates " + std::to_string(rho[i]).substr(0, 4) +
                   " with the others' colors (needs " +
                   std::to_string(options.min_correlation).substr(0, 4) + ")";
    } else if (!(after[i] <= options.max_residual_ratio * typical)) {
      out.reason = "photometric residual " + std::to_string(after[i]).substr(0, 5) +
                   " stays above " + std::to_string(options.max_residual_ratio).substr(0, 4) +
                   " x the holding images' " + std::to_string(typical).substr(0, 5);
    } else if (out.moved_px < options.min_move_px) {
      out.reason = "moved under " + std::to_string(options.min_move_px).substr(0, 4) + " px: kept";
    } else {
      out.accepted = true;
      out.world_from_camera = moved;
    }
  }
  result.time_ms = MsSince(t0);
  return result;
}

}  // namespace

JointResult SolveJointPhotometric(const std::vector<JointImage>& images,
                                  const std::vector<Eigen::Vector3d>& points,
                                  const std::vector<JointObservation>& observations,
                                  const JointPhotometricOptions& options) {
  options.Validate();
  const auto t0 = std::chrono::steady_clock::now();
  const size_t n_images = images.size();
  for (size_t i = 0; i < n_images; ++i) {
    LIMNER_CHECK(images[i].camera != nullptr, "joint: image " << i << " has no camera");
    const ImageView& g = images[i].gray;
    if (g.data != nullptr)
      LIMNER_CHECK(g.width == images[i].camera->width && g.height == images[i].camera->height,
                   "joint: image " << i << " is " << g.width << "x" << g.height
                                   << ", not its camera's size");
  }
  std::vector<JointObservation> obs = observations;
  for (const JointObservation& o : obs)
    LIMNER_CHECK(o.point < points.size() && o.image < n_images,
                 "joint: observation names point " << o.point << " / image " << o.image);
  std::sort(obs.begin(), obs.end(), [](const JointObservation& a, const JointObservation& b) {
    return a.point != b.point ? a.point < b.point : a.image < b.image;
  });

  // Rounds: the images accepted in one hold in the next, so an image that
  // overlaps only other coarse images is reached through them.
  std::vector<JointImage> current = images;
  JointResult result;
  result.images.resize(n_images);
  std::vector<char> done(n_images, 0);
  const int rounds = options.move_refined ? 1 : options.rounds;
  for (int round = 0; round < rounds; ++round) {
    JointResult r = SolveRound(current, points, obs, options);
    result.points = std::max(result.points, r.points);
    result.observations += r.observations;
    result.iterations += r.iterations;
    int accepted = 0;
    for (size_t i = 0; i < n_images; ++i) {
      if (done[i]) continue;
      // An image holding this round keeps the outcome of the round it moved
      // in; the others take this round's.
      if (round == 0 || !current[i].refined || r.images[i].accepted) result.images[i] = r.images[i];
      if (r.images[i].accepted) {
        done[i] = 1;
        ++accepted;
        if (!current[i].refined || options.move_refined) {
          current[i].world_from_camera = r.images[i].world_from_camera;
          current[i].refined = true;
        }
      }
    }
    if (accepted == 0) break;
    result.rounds = round + 1;
  }
  result.time_ms = MsSince(t0);
  return result;
}

}  // namespace limner
