#include "engine/align/alignment.h"

#include <ceres/ceres.h>
#include <ceres/cubic_interpolation.h>
#include <ceres/rotation.h>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <memory>
#include <sstream>
#include <vector>

#include "engine/align/image_edges.h"
#include "engine/align/lidar_edges.h"
#include "engine/align/nid.h"
#include "engine/core/check.h"
#include "engine/core/clock.h"

namespace limner {

const char* AlignMethodName(AlignMethod method) {
  switch (method) {
    case AlignMethod::kEdges:
      return "edges";
    case AlignMethod::kRoad:
      return "road";
    case AlignMethod::kNone:
      break;
  }
  return "";
}

AlignMethod ParseAlignMethod(const std::string& name) {
  if (name.empty()) return AlignMethod::kNone;
  if (name == "edges") return AlignMethod::kEdges;
  if (name == "road") return AlignMethod::kRoad;
  LIMNER_THROW("unknown alignment method '" << name << "' (expected edges or road)");
}

void AlignOptions::Validate() const {
  LIMNER_CHECK(search_rotation_deg >= 0 && search_rotation_deg <= 30,
               "search_rotation_deg must be in [0, 30], got " << search_rotation_deg);
  LIMNER_CHECK(search_translation_m >= 0 && search_translation_m <= 5,
               "search_translation_m must be in [0, 5], got " << search_translation_m);
  LIMNER_CHECK(threads >= 1, "align threads must be >= 1");
  LIMNER_CHECK(min_edge_points >= 6, "min_edge_points must be >= 6");
  LIMNER_CHECK(edge_only_min_edge_points >= min_edge_points,
               "edge_only_min_edge_points must be >= min_edge_points");
  LIMNER_CHECK(edge_only_min_inlier_fraction >= 0 && edge_only_min_inlier_fraction <= 1,
               "edge_only_min_inlier_fraction must be in [0, 1]");
  LIMNER_CHECK(min_image_edge_pixels >= 0, "min_image_edge_pixels must be >= 0");
  LIMNER_CHECK(min_condition >= 0 && min_condition < 1, "min_condition must be in [0, 1)");
  LIMNER_CHECK(gate_coarse_px >= gate_mid_px && gate_mid_px >= gate_fine_px && gate_fine_px > 0,
               "match gates must shrink: coarse >= mid >= fine > 0");
  LIMNER_CHECK(seeds >= 1 && seeds <= 32, "seeds must be in [1, 32]");
  LIMNER_CHECK(outer_iterations >= 1 && outer_iterations <= 10, "outer_iterations in [1, 10]");
  LIMNER_CHECK(inlier_gate_px > 0, "inlier_gate_px must be > 0");
  LIMNER_CHECK(nid_highpass_px >= 0 && nid_local_contrast_px >= 0,
               "nid_highpass_px and nid_local_contrast_px must be >= 0");
  LIMNER_CHECK(wide_search_deg >= 0 && wide_search_deg <= 15 && wide_step_deg >= 0.25,
               "wide_search_deg must be in [0, 15] and wide_step_deg >= 0.25");
  LIMNER_CHECK(wide_candidates >= 1 && wide_keep >= 0 && wide_samples >= 100,
               "wide_candidates >= 1, wide_keep >= 0, wide_samples >= 100");
  LIMNER_CHECK(min_edge_gain >= 0 && min_edge_gain < 1, "min_edge_gain must be in [0, 1)");
  LIMNER_CHECK(nid_edge_weight >= 0 && nid_fine_edge_weight >= 0,
               "nid_edge_weight and nid_fine_edge_weight must be >= 0");
  LIMNER_CHECK(edge_trust_inliers[0] >= 0 && edge_trust_inliers[1] > edge_trust_inliers[0],
               "edge_trust_inliers must be increasing and >= 0");
  LIMNER_CHECK(road_min_error_px >= 0 && road_max_edge_loss >= 0 && road_max_nid_loss >= 0,
               "road_min_error_px, road_max_edge_loss and road_max_nid_loss must be >= 0, got "
                   << road_min_error_px << ", " << road_max_edge_loss << ", " << road_max_nid_loss);
  LIMNER_CHECK(sparse_min_edge_points >= 6 && sparse_min_edge_points <= min_edge_points,
               "sparse_min_edge_points must be in [6, min_edge_points]");
  LIMNER_CHECK(inlier_growth >= 1, "inlier_growth must be >= 1");
  LIMNER_CHECK(max_informative_nid > 0 && max_informative_nid <= 1,
               "max_informative_nid must be in (0, 1]");
  LIMNER_CHECK(agreement_starts >= 0 && agreement_starts <= 4, "agreement_starts in [0, 4]");
  LIMNER_CHECK(agreement_min_agree >= 0 && agreement_min_agree <= agreement_starts,
               "agreement_min_agree must be in [0, agreement_starts]");
  LIMNER_CHECK(agreement_turn_deg > 0 && agreement_tol_deg > 0,
               "agreement_turn_deg and agreement_tol_deg must be > 0");
  if (road_fallback) road.Validate();
}

namespace {

using Clock = std::chrono::steady_clock;
// Fewer edge points than this do not check a road-fallback pose.
constexpr int kRoadCheckEdges = 50;

// camera_from_local: p_camera = R * p_local + t (p_local = Scene::positions).
struct Pose {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
};

Eigen::Matrix3d ExpSO3(const Eigen::Vector3d& w) {
  const double a = w.norm();
  if (a < 1e-15) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(a, w / a).toRotationMatrix();
}

// Left perturbation in the camera frame: rotation about the camera centre,
// then a shift of the camera frame.
Pose Apply(const double* xi, const Pose& T) {
  const Eigen::Matrix3d dR = ExpSO3(Eigen::Vector3d(xi[0], xi[1], xi[2]));
  Pose out;
  out.R = dR * T.R;
  out.t = dR * T.t + Eigen::Vector3d(xi[3], xi[4], xi[5]);
  return out;
}

Pose FromWorldFromCamera(const Rigid3d& world_from_camera, const Eigen::Vector3d& origin) {
  const Rigid3d cw = world_from_camera.Inverse();
  Pose p;
  p.R = cw.rotation.toRotationMatrix();
  p.t = cw * origin;
  return p;
}

Rigid3d ToWorldFromCamera(const Pose& p, const Eigen::Vector3d& origin) {
  Eigen::Matrix3d R = p.R;
  const Eigen::Quaterniond q(R);
  const Rigid3d cw(q, p.t - R * origin);
  return cw.Inverse();
}

double RotationDeg(const Pose& a, const Pose& b) {
  const Eigen::AngleAxisd aa(a.R * b.R.transpose());
  return std::fabs(aa.angle()) * 180.0 / M_PI;
}

// Distance between camera centres (m).
double CentreDistance(const Pose& a, const Pose& b) {
  return ((-a.R.transpose() * a.t) - (-b.R.transpose() * b.t)).norm();
}

inline double Scalar(double x) { return x; }
template <typename T, int N>
inline double Scalar(const ceres::Jet<T, N>& j) {
  return j.a;
}

using DtGrid = ceres::Grid2D<float, 1>;
using DtInterpolator = ceres::BiCubicInterpolator<DtGrid>;

struct LevelField {
  explicit LevelField(const DistanceLevel& l)
      : level(l), grid(l.dt.data(), 0, l.height, 0, l.width), interp(grid) {}
  const DistanceLevel& level;
  DtGrid grid;
  DtInterpolator interp;

  // Distance (full-res px) at a full-res position, clipped to `clip`.
  double Distance(double u, double v, double clip) const {
    const double s = level.scale;
    const double c = (u + 0.5) / s - 0.5, r = (v + 0.5) / s - 0.5;
    if (!(c >= 0 && r >= 0 && c <= level.width - 1 && r <= level.height - 1)) return clip;
    double d;
    interp.Evaluate(r, c, &d);
    return std::min(clip, std::max(0.0, d * s));
  }
};

// Point-to-edge distance of one LiDAR edge point, gated: beyond the gate the
// residual is constant, so far points neither pull nor push.
struct EdgeResidual {
  EdgeResidual(const Camera* camera, const LevelField* field, const Eigen::Vector3d& p_camera,
               double gate)
      : camera(camera), field(field), p(p_camera), gate(gate) {}
  const Camera* camera;
  const LevelField* field;
  Eigen::Vector3d p;
  double gate;

  template <typename T>
  bool operator()(const T* xi, T* residual) const {
    const T p0[3] = {T(p[0]), T(p[1]), T(p[2])};
    T pc[3];
    ceres::AngleAxisRotatePoint(xi, p0, pc);
    pc[0] += xi[3];
    pc[1] += xi[4];
    pc[2] += xi[5];
    T uv[2];
    if (!camera->Project(pc, uv)) {
      residual[0] = T(gate);
      return true;
    }
    const double s = field->level.scale;
    const T col = (uv[0] + 0.5) / s - 0.5;
    const T row = (uv[1] + 0.5) / s - 0.5;
    if (!(Scalar(col) >= 0 && Scalar(row) >= 0 && Scalar(col) <= field->level.width - 1 &&
          Scalar(row) <= field->level.height - 1)) {
      residual[0] = T(gate);
      return true;
    }
    T d;
    field->interp.Evaluate(row, col, &d);
    d = d * s;
    if (Scalar(d) >= gate) {
      residual[0] = T(gate);
    } else if (Scalar(d) < 0) {
      residual[0] = T(0) * d;  // bicubic undershoot at an edge pixel
    } else {
      residual[0] = d;
    }
    return true;
  }
};

struct EdgeSet {
  std::vector<Eigen::Vector3d> local;  // scene-local positions
  int depth = 0, intensity = 0;
  size_t size() const { return local.size(); }
};

EdgeSet Extract(const Scene& scene, const Camera& camera, const Pose& T,
                const LidarEdgeOptions& o) {
  LidarEdges e;
  ExtractLidarEdges(scene, camera, T.R, T.t, o, &e);
  EdgeSet s;
  s.local.reserve(e.size());
  for (const auto& p : e.points) s.local.push_back(p.cast<double>());
  s.depth = e.depth_edges;
  s.intensity = e.intensity_edges;
  return s;
}

struct ChamferStats {
  double mean_clipped = 0;  // mean of min(d, clip)
  double rms_clipped = 0;   // sqrt(mean(min(d, clip)^2))
  double inlier_rms = 0;    // RMS over d < inlier gate
  double inlier_fraction = 0;
};

ChamferStats Chamfer(const EdgeSet& edges, const Pose& T, const Camera& camera,
                     const LevelField& field, double clip, double inlier_gate) {
  ChamferStats s;
  if (edges.size() == 0) return s;
  double sum = 0, sum2 = 0, in2 = 0;
  int inliers = 0;
  for (const auto& p : edges.local) {
    const Eigen::Vector3d pc = T.R * p + T.t;
    Eigen::Vector2d uv;
    double d = clip;
    if (camera.Project(pc, &uv)) d = field.Distance(uv.x(), uv.y(), clip);
    sum += d;
    sum2 += d * d;
    if (d < inlier_gate) {
      in2 += d * d;
      ++inliers;
    }
  }
  const double n = static_cast<double>(edges.size());
  s.mean_clipped = sum / n;
  s.rms_clipped = std::sqrt(sum2 / n);
  s.inlier_rms = inliers > 0 ? std::sqrt(in2 / inliers) : clip;
  s.inlier_fraction = inliers / n;
  return s;
}

struct RefineOut {
  Pose pose;
  double final_cost = 0;
  Eigen::Matrix<double, 6, 6> H = Eigen::Matrix<double, 6, 6>::Zero();
  int active = 0;  // residuals inside the gate at the end
};

// Keeps the camera centre near the start's: a single image constrains the
// position weakly (along the optical axis above all), so without it the
// translation drifts into clutter. r = w * (c(xi) - c_start), where
// c(xi) = c0 - R0^T Exp(-w) v for the left perturbation of Apply().
struct CentrePrior {
  CentrePrior(const Pose& T0, const Eigen::Vector3d& c_start, double weight)
      : Rt(T0.R.transpose()), offset(-T0.R.transpose() * T0.t - c_start), w(weight) {}
  Eigen::Matrix3d Rt;
  Eigen::Vector3d offset;
  double w;
  template <typename T>
  bool operator()(const T* xi, T* r) const {
    const T neg[3] = {-xi[0], -xi[1], -xi[2]};
    const T v[3] = {xi[3], xi[4], xi[5]};
    T ev[3];
    ceres::AngleAxisRotatePoint(neg, v, ev);
    for (int k = 0; k < 3; ++k)
      r[k] =
          T(w) * (T(offset[k]) - (T(Rt(k, 0)) * ev[0] + T(Rt(k, 1)) * ev[1] + T(Rt(k, 2)) * ev[2]));
    return true;
  }
};

struct RefineSetup {
  bool rotation_only = false;
  bool want_hessian = false;
  int max_iterations = 25;
  Eigen::Vector3d c_start = Eigen::Vector3d::Zero();
};

RefineOut Refine(const EdgeSet& edges, const Pose& T0, const Camera& camera,
                 const LevelField& field, double gate, const AlignOptions& options,
                 const RefineSetup& setup) {
  const bool want_hessian = setup.want_hessian;
  double xi[6] = {0, 0, 0, 0, 0, 0};
  ceres::Problem::Options po;
  po.loss_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  ceres::Problem problem(po);
  ceres::HuberLoss loss(std::max(0.5, gate / 3.0));
  for (const auto& p : edges.local) {
    const Eigen::Vector3d pc = T0.R * p + T0.t;
    problem.AddResidualBlock(new ceres::AutoDiffCostFunction<EdgeResidual, 1, 6>(
                                 new EdgeResidual(&camera, &field, pc, gate)),
                             &loss, xi);
  }
  if (setup.rotation_only) {
    problem.SetManifold(xi, new ceres::SubsetManifold(6, {3, 4, 5}));
  } else if (options.translation_prior_px > 0) {
    const double sigma = std::max(0.02, options.search_translation_m);
    const double w =
        options.translation_prior_px * std::sqrt(static_cast<double>(edges.size())) / sigma;
    problem.AddResidualBlock(
        new ceres::AutoDiffCostFunction<CentrePrior, 3, 6>(new CentrePrior(T0, setup.c_start, w)),
        nullptr, xi);
  }
  ceres::Solver::Options so;
  so.linear_solver_type = ceres::DENSE_QR;
  so.max_num_iterations = setup.max_iterations;
  so.num_threads = options.threads;
  so.logging_type = ceres::SILENT;
  so.minimizer_progress_to_stdout = false;
  so.function_tolerance = 1e-6;
  so.parameter_tolerance = 1e-7;
  ceres::Solver::Summary summary;
  ceres::Solve(so, &problem, &summary);
  RefineOut out;
  out.pose = Apply(xi, T0);
  out.final_cost = summary.final_cost;
  if (want_hessian) {
    ceres::CRSMatrix J;
    double cost = 0;
    std::vector<double> residuals;
    problem.Evaluate(ceres::Problem::EvaluateOptions(), &cost, &residuals, nullptr, &J);
    Eigen::Matrix<double, 6, 6> H = Eigen::Matrix<double, 6, 6>::Zero();
    for (int r = 0; r < std::min<int>(J.num_rows, static_cast<int>(edges.size())); ++r) {
      Eigen::Matrix<double, 6, 1> row = Eigen::Matrix<double, 6, 1>::Zero();
      bool nonzero = false;
      for (int k = J.rows[r]; k < J.rows[r + 1]; ++k) {
        row[J.cols[k]] = J.values[k];
        nonzero |= J.values[k] != 0;
      }
      out.active += nonzero;
      H += row * row.transpose();
    }
    out.H = H;
  }
  return out;
}

struct Seed {
  double score;
  Eigen::Vector3d rotvec;
};

// Mean clipped distance of the points (camera frame at the start) rotated
// about the camera centre by rotvec.
double RotationScore(const std::vector<Eigen::Vector3f>& pc, const Eigen::Vector3d& rotvec,
                     const Camera& camera, const DistanceLevel& level, float clip) {
  const Eigen::Matrix3f R = ExpSO3(rotvec).cast<float>();
  double sum = 0;
  for (const auto& p : pc) {
    const Eigen::Vector3f q = R * p;
    float uv[2];
    float d = clip;
    if (camera.Project(q.data(), uv)) d = std::min(clip, level.DistanceFull(uv[0], uv[1], clip));
    sum += d;
  }
  return sum / std::max<size_t>(1, pc.size());
}

std::vector<Seed> CoarseSearch(const EdgeSet& edges, const Pose& T0, const Camera& camera,
                               const DistanceLevel& level, double clip_px,
                               const AlignOptions& options) {
  // Subsample the points evenly.
  std::vector<Eigen::Vector3f> pc;
  const size_t max_pts = 800;
  const double stride = std::max(1.0, static_cast<double>(edges.size()) / max_pts);
  for (double k = 0; k < edges.size(); k += stride) {
    pc.push_back((T0.R * edges.local[static_cast<size_t>(k)] + T0.t).cast<float>());
  }
  const double f = 0.5 * (camera.fx + camera.fy);
  const double range = options.search_rotation_deg * M_PI / 180.0;
  // Grid step ~ the clip radius in the image, so the basin of each cell
  // overlaps its neighbours'.
  double step = std::max(0.8 * clip_px / f, 0.25 * M_PI / 180.0);
  const int n = range > 0 ? static_cast<int>(std::ceil(range / step)) : 0;
  if (n > 0) step = range / n;
  std::vector<Seed> all;
  all.reserve((2 * n + 1) * (2 * n + 1) * (2 * n + 1));
  for (int i = -n; i <= n; ++i)
    for (int j = -n; j <= n; ++j)
      for (int k = -n; k <= n; ++k) {
        const Eigen::Vector3d w(i * step, j * step, k * step);
        all.push_back({RotationScore(pc, w, camera, level, clip_px), w});
      }
  std::sort(all.begin(), all.end(), [](const Seed& a, const Seed& b) { return a.score < b.score; });
  std::vector<Seed> seeds;
  for (const Seed& s : all) {
    bool far = true;
    for (const Seed& t : seeds) far &= (s.rotvec - t.rotvec).lpNorm<Eigen::Infinity>() > 1.5 * step;
    if (far) seeds.push_back(s);
    if (static_cast<int>(seeds.size()) >= options.seeds) break;
  }
  // Local refinement of each seed on a finer grid.
  for (Seed& s : seeds) {
    const double h = step / 4;
    Seed best = s;
    for (int i = -2; i <= 2; ++i)
      for (int j = -2; j <= 2; ++j)
        for (int k = -2; k <= 2; ++k) {
          const Eigen::Vector3d w = s.rotvec + Eigen::Vector3d(i * h, j * h, k * h);
          const double sc = RotationScore(pc, w, camera, level, clip_px);
          if (sc < best.score) best = {sc, w};
        }
    s = best;
  }
  return seeds;
}

// NID of the scene seen from T on one level, with samples collected at T.
struct NidContext {
  const Scene* scene;
  const Camera* camera;
  const NidImagePyramid* pyramid;
  NidSampleOptions sample_options;
  int evaluations = 0;
  int reused = 0;  // of which answered from a search's memo of visited points
};

double NidAt(NidContext* ctx, const NidSamples& s, const Pose& T, int level) {
  ++ctx->evaluations;
  return EvaluateNid(s, *ctx->camera, T.R.cast<float>(), T.t.cast<float>(),
                     ctx->pyramid->level(level))
      .nid;
}

// Samples linearized at `base`, for the polish where the pose stays close.
struct NidLinearSet {
  NidLinearSamples lin;
  Pose base;
};

NidLinearSet Linearize(const NidContext& ctx, const NidSamples& s, const Pose& base) {
  NidLinearSet set;
  set.base = base;
  PrepareNidSamples(s, *ctx.camera, base.R.cast<float>(), base.t.cast<float>(), &set.lin);
  return set;
}

double NidAt(NidContext* ctx, const NidLinearSet& set, const Pose& T, int level) {
  ++ctx->evaluations;
  const Eigen::Matrix3d dR = T.R * set.base.R.transpose();
  const Eigen::Vector3d dt = T.t - dR * set.base.t;
  return EvaluateNidLinear(set.lin, dR.cast<float>(), dt.cast<float>(), ctx->pyramid->level(level))
      .nid;
}

// Median image displacement (px) of the samples between poses A and B.
double SampleDisplacement(const NidLinearSamples& lin, const Pose& A, const Pose& B) {
  std::vector<double> d;
  const Eigen::Matrix3d dR = B.R * A.R.transpose();
  const Eigen::Vector3d dt = B.t - dR * A.t;
  for (size_t k = 0; k < lin.size(); k += 5) {
    // lin.pc is at its base; A and B are both close to it, so the shift
    // between A and B of a base point is what the projection Jacobian gives.
    const Eigen::Vector3d pa = lin.pc[k].cast<double>();
    const Eigen::Vector3d pb = dR * pa + dt;
    if (!(pb.z() > 1e-3)) continue;
    const double dx = pb.x() / pb.z() - pa.x() / pa.z(), dy = pb.y() / pb.z() - pa.y() / pa.z();
    const Eigen::Vector4f& J = lin.J[k];
    d.push_back(std::hypot(J[0] * dx + J[1] * dy, J[2] * dx + J[3] * dy));
  }
  if (d.empty()) return 0;
  std::nth_element(d.begin(), d.begin() + d.size() / 2, d.end());
  return d[d.size() / 2];
}

// Every `step`-th sample, for the cheap coarse stages.
NidSamples Subsample(const NidSamples& s, size_t max_points) {
  if (s.size() <= max_points) return s;
  NidSamples out;
  const double step = static_cast<double>(s.size()) / max_points;
  for (size_t k = 0; k < max_points; ++k) {
    const size_t i = static_cast<size_t>(k * step);
    out.local.push_back(s.local[i]);
    out.bin.push_back(s.bin[i]);
    out.frac.push_back(s.frac[i]);
  }
  return out;
}

NidSamples Collect(NidContext* ctx, const Pose& T, size_t max_points) {
  NidSampleOptions o = ctx->sample_options;
  o.max_points = max_points;
  NidSamples s;
  CollectNidSamples(*ctx->scene, *ctx->camera, T.R, T.t, o, &s);
  return s;
}

double MedianDepth(const NidSamples& s, const Pose& T) {
  std::vector<double> z;
  for (size_t k = 0; k < s.size(); k += 7) z.push_back((T.R * s.local[k].cast<double>() + T.t).z());
  if (z.empty()) return 10.0;
  std::nth_element(z.begin(), z.begin() + z.size() / 2, z.end());
  return z[z.size() / 2];
}

// Mean clipped point-to-edge distance (full-resolution px) for the
// photometric searches, which evaluate it thousands of times: float
// projection and a bilinear distance lookup (continuous in the pose, unlike
// the nearest-pixel lookup, and ~3x cheaper than the bicubic of Chamfer).
struct FastEdgeScore {
  std::vector<Eigen::Vector3f> local;
  const DistanceLevel* level = nullptr;
  float clip = 10;

  double operator()(const Camera& camera, const Pose& T) const {
    if (local.empty()) return 0;
    const Eigen::Matrix3f R = T.R.cast<float>();
    const Eigen::Vector3f t = T.t.cast<float>();
    const int w = level->width, h = level->height;
    const float* dt = level->dt.data();
    double sum = 0;
    for (const Eigen::Vector3f& p : local) {
      const Eigen::Vector3f pc = R * p + t;
      float uv[2];
      float d = clip;
      if (camera.Project(pc.data(), uv)) {
        const float c = level->ToLevel(uv[0]), r = level->ToLevel(uv[1]);
        if (c >= 0 && r >= 0 && c < w - 1 && r < h - 1) {
          const int x = static_cast<int>(c), y = static_cast<int>(r);
          const float fx = c - x, fy = r - y;
          const float* a = dt + static_cast<size_t>(y) * w + x;
          const float* b = a + w;
          const float v =
              (1 - fy) * ((1 - fx) * a[0] + fx * a[1]) + fy * ((1 - fx) * b[0] + fx * b[1]);
          d = std::min(clip, v * level->scale);
        }
      }
      sum += d;
    }
    return sum / local.size();
  }
};

struct NidSearchSetup {
  int level = 0;
  double step = 0.5, min_step = 0.02;  // in degrees (translation: unit_m per degree)
  double unit_m = 0.1;
  bool translation = true;
  int max_evaluations = 300;
  const Pose* start = nullptr;  // bounds are measured from it
  double max_rot_deg = 10, max_centre_m = 0.5;
  // Minimizes NID + edge_weight * (mean clipped edge distance) / clip.
  double edge_weight = 0;
  const FastEdgeScore* edges = nullptr;
};

// Hooke-Jeeves pattern search of the NID over the left perturbation of T0
// (rotation in degrees, translation in unit_m per degree).
template <typename SampleSet>
Pose NidSearch(NidContext* ctx, const SampleSet& s, const Pose& T0, const NidSearchSetup& st,
               double* best_nid) {
  const int dims = st.translation ? 6 : 3;
  auto pose_of = [&](const Eigen::Matrix<double, 6, 1>& x) {
    double xi[6];
    for (int k = 0; k < 3; ++k) xi[k] = x[k] * M_PI / 180.0;
    for (int k = 3; k < 6; ++k) xi[k] = x[k] * st.unit_m;
    return Apply(xi, T0);
  };
  // The pattern search revisits points (the reverse of an accepted step,
  // the neighbours of a base explored before a failed pattern move): those
  // are looked up, not re-evaluated. Only bit-identical parameters match, so
  // the values are exactly those of an evaluation, and a lookup still counts
  // against the budget, so the search takes the same path as without it.
  std::vector<std::pair<Eigen::Matrix<double, 6, 1>, double>> seen;
  seen.reserve(st.max_evaluations + 16);
  auto eval = [&](const Eigen::Matrix<double, 6, 1>& x) {
    const Pose T = pose_of(x);
    if (st.start && (RotationDeg(T, *st.start) > st.max_rot_deg ||
                     CentreDistance(T, *st.start) > st.max_centre_m))
      return std::numeric_limits<double>::infinity();
    for (const auto& e : seen) {
      if (std::memcmp(e.first.data(), x.data(), sizeof(double) * 6) == 0) {
        ++ctx->evaluations;
        ++ctx->reused;
        return e.second;
      }
    }
    double v = NidAt(ctx, s, T, st.level);
    if (st.edge_weight > 0) v += st.edge_weight * (*st.edges)(*ctx->camera, T) / st.edges->clip;
    seen.emplace_back(x, v);
    return v;
  };
  Eigen::Matrix<double, 6, 1> base = Eigen::Matrix<double, 6, 1>::Zero();
  double f_base = eval(base);
  double step = st.step;
  const int e0 = ctx->evaluations;
  auto explore = [&](Eigen::Matrix<double, 6, 1> x, double fx, double* f_out) {
    for (int d = 0; d < dims; ++d) {
      for (int sign : {1, -1}) {
        Eigen::Matrix<double, 6, 1> y = x;
        y[d] += sign * step;
        const double fy = eval(y);
        if (fy < fx) {
          x = y, fx = fy;
          break;
        }
      }
    }
    *f_out = fx;
    return x;
  };
  while (step >= st.min_step && ctx->evaluations - e0 < st.max_evaluations) {
    double f_new;
    Eigen::Matrix<double, 6, 1> x = explore(base, f_base, &f_new);
    if (f_new < f_base) {
      // Pattern moves while they keep paying.
      while (ctx->evaluations - e0 < st.max_evaluations) {
        const Eigen::Matrix<double, 6, 1> dir = x - base;
        base = x, f_base = f_new;
        double f_pat;
        const Eigen::Matrix<double, 6, 1> y = explore(base + dir, eval(base + dir), &f_pat);
        if (f_pat < f_base) {
          x = y, f_new = f_pat;
        } else {
          break;
        }
      }
    } else {
      step *= 0.5;
    }
  }
  *best_nid = f_base;
  return pose_of(base);
}

// The lowest NID over a coarse grid of rotations about the start
// (+-search_rotation_deg in wide_step_deg steps, at least 1 deg, on the
// coarsest level, wide_samples samples): whether the
// intensity shares information with the image anywhere in the search region.
// At the start alone a wrong pose looks uninformative too.
double BestNidOverRotations(NidContext* ctx, const NidSamples& s0, const Pose& start,
                            const AlignOptions& options) {
  const NidLinearSet probe = Linearize(*ctx, Subsample(s0, options.wide_samples), start);
  const int level = ctx->pyramid->num_levels() - 1;
  const double step = std::max(1.0, options.wide_step_deg);
  const int n = static_cast<int>(std::floor(options.search_rotation_deg / step + 1e-9));
  double best = NidAt(ctx, probe, start, level);
  for (int i = -n; i <= n; ++i)
    for (int j = -n; j <= n; ++j)
      for (int k = -n; k <= n; ++k) {
        const double r = M_PI / 180 * step;
        const double xi[6] = {i * r, j * r, k * r, 0, 0, 0};
        best = std::min(best, NidAt(ctx, probe, Apply(xi, start), level));
      }
  return best;
}

int StageLevel(double gate_px, int levels) {
  // Coarsest level at which the gate still spans >= ~7 level pixels.
  int l = 0;
  while (l + 1 < levels && gate_px / (1 << (l + 1)) >= 7.0) ++l;
  return l;
}

// One run of the estimator from `coarse_world_from_camera`. With `guards`
// false (the agreement test's extra starts) it returns the polished pose as
// `world_from_camera` without judging it (`refined` stays false).
AlignResult AlignFromStart(const Scene& scene, const Camera& camera,
                           const Rigid3d& coarse_world_from_camera, const ImageView& image,
                           const AlignOptions& options, bool guards) {
  LIMNER_CHECK(image.width == camera.width && image.height == camera.height,
               "image is " << image.width << "x" << image.height << " but camera '" << camera.name
                           << "' is " << camera.width << "x" << camera.height);
  const auto t_start = Clock::now();
  AlignResult result;
  result.world_from_camera = coarse_world_from_camera;

  // Image edges and distance fields.
  ImageEdgeOptions eo;
  eo.levels = 3;
  ImageEdgePyramid pyramid;
  pyramid.Build(image, eo);
  std::vector<std::unique_ptr<LevelField>> fields;
  for (int l = 0; l < pyramid.num_levels(); ++l)
    fields.push_back(std::make_unique<LevelField>(pyramid.level(l)));
  const LevelField& full = *fields[0];
  result.image_edge_pixels = pyramid.level(0).edge_pixels;

  const Pose start = FromWorldFromCamera(coarse_world_from_camera, scene.origin);
  // Photometric score of LiDAR intensity against image gray.
  const auto t_nid0 = Clock::now();
  NidImagePyramid nid_pyr;
  nid_pyr.Build(image, 4, options.nid_highpass_px);
  NidSampleOptions nso;
  nso.local_contrast_px = options.nid_local_contrast_px;
  NidContext ctx{&scene, &camera, &nid_pyr, nso};
  const NidSamples s0 = Collect(&ctx, start, options.nid_samples);
  bool use_nid = static_cast<int>(s0.size()) >= options.min_nid_samples;
  if (use_nid) result.nid_before = result.nid_after = NidAt(&ctx, s0, start, 0);
  result.nid_samples = static_cast<int>(s0.size());
  // Intensity that shares next to no information with the image (NID near 1
  // at the start) neither checks a pose nor marks edges: the scene is then
  // aligned as one without intensity, on its depth edges, with those guards.
  if (use_nid) result.nid_probe = BestNidOverRotations(&ctx, s0, start, options);
  result.intensity_uninformative = use_nid && result.nid_probe > options.max_informative_nid;
  if (result.intensity_uninformative) use_nid = false;
  LidarEdgeOptions lo;
  lo.intensity_edges = !result.intensity_uninformative;
  const auto t_edges = Clock::now();
  const EdgeSet e0 = Extract(scene, camera, start, lo);
  result.edge_points = static_cast<int>(e0.size());
  result.depth_edge_points = e0.depth;
  result.intensity_edge_points = e0.intensity;
  result.time_edges_ms = MsSince(t_edges);
  // Translation steps of the photometric search move a point at the median
  // depth as far as one degree of rotation does.
  const double unit_m = std::clamp(MedianDepth(s0, start) * M_PI / 180.0, 0.02, 0.2);
  result.time_nid_ms = MsSince(t_nid0);

  const double kScoreClip = 10.0;
  const ChamferStats before = Chamfer(e0, start, camera, full, kScoreClip, options.inlier_gate_px);
  result.score_before = before.mean_clipped;
  const double start_error =
      std::max(10.0, Chamfer(e0, start, camera, full, 30.0, options.inlier_gate_px).rms_clipped);
  auto reject = [&](const std::string& why) {
    result.refined = false;
    result.method = AlignMethod::kNone;
    result.reason = why;
    result.world_from_camera = coarse_world_from_camera;
    result.reprojection_error_px = start_error;
    if (guards && options.road_fallback && scene.intensity.size() == scene.size() &&
        scene.size() > 0) {
      result.road_tried = true;
      result.road =
          AlignRoadStructure(scene, camera, coarse_world_from_camera, image, options.road);
      if (result.road.accepted) {
        // The edges and the NID at the road's pose, against the start's.
        const Pose P = FromWorldFromCamera(result.road.world_from_camera, scene.origin);
        const EdgeSet er = Extract(scene, camera, P, lo);
        const ChamferStats wide = Chamfer(er, P, camera, full, 30.0, options.inlier_gate_px);
        const double edge_score =
            Chamfer(er, P, camera, full, kScoreClip, options.inlier_gate_px).mean_clipped;
        const double nid = use_nid ? NidAt(&ctx, s0, P, 0) : result.nid_after;
        // A handful of edges scores noise; with neither check there is
        // nothing to catch a wrong road pose.
        const bool check_edges = result.edge_points >= kRoadCheckEdges;
        std::ostringstream contra;
        if (!check_edges && !use_nid)
          contra << "nothing to check it against (" << result.edge_points
                 << " edge points, no photometric samples)";
        else if (check_edges &&
                 !(edge_score <= result.score_before * (1 + options.road_max_edge_loss)))
          contra << "its edge score is worse: " << result.score_before << " -> " << edge_score;
        else if (use_nid && !(nid <= result.nid_before + options.road_max_nid_loss))
          contra << "its NID is worse: " << result.nid_before << " -> " << nid;
        if (contra.str().empty()) {
          result.refined = true;
          result.method = AlignMethod::kRoad;
          result.reason.clear();
          result.world_from_camera = result.road.world_from_camera;
          result.score_after = edge_score;
          result.nid_after = nid;
          result.inlier_fraction = wide.inlier_fraction;
          result.reprojection_error_px = std::max(options.road_min_error_px, wide.rms_clipped);
          result.stage_poses.emplace_back("road", result.world_from_camera);
        } else {
          result.road.accepted = false;
          result.road.reason = "its pose contradicts the image: " + contra.str();
          result.road.world_from_camera = coarse_world_from_camera;
        }
      }
      if (!result.road.accepted) result.reason += "; road structure: " + result.road.reason;
    }
    result.time_ms = MsSince(t_start);
    return result;
  };
  if (result.image_edge_pixels < options.min_image_edge_pixels)
    return reject("too few image edges: " + std::to_string(result.image_edge_pixels));
  // A sparse scan is estimated too when the photometric score can check it;
  // the agreement guard (AlignImage) then has the last word.
  result.sparse = use_nid && result.edge_points < options.min_edge_points;
  const int min_edge_points =
      result.sparse ? options.sparse_min_edge_points : options.min_edge_points;
  if (result.edge_points < min_edge_points)
    return reject("too few edges: " + std::to_string(result.edge_points));

  // Coarse search over rotation at the coarsest level, then each seed is
  // refined there (rotation only: a translation error of the start is
  // mostly absorbed by rotation at this resolution).
  const auto t_search = Clock::now();
  const int levels = pyramid.num_levels();
  const int coarse_level = StageLevel(options.gate_coarse_px, levels);
  std::vector<Seed> seeds = CoarseSearch(e0, start, camera, pyramid.level(coarse_level),
                                         1.5 * options.gate_coarse_px, options);
  result.seeds_tried = static_cast<int>(seeds.size());
  auto record = [&](const char* stage, const Pose& P) {
    result.stage_poses.emplace_back(stage, ToWorldFromCamera(P, scene.origin));
  };
  Pose best = start;
  double best_cost = std::numeric_limits<double>::infinity();
  std::vector<Pose> candidates;
  for (const Seed& sd : seeds) {
    const double xi[6] = {sd.rotvec[0], sd.rotvec[1], sd.rotvec[2], 0, 0, 0};
    RefineSetup rs;
    rs.rotation_only = true;
    const RefineOut r = Refine(e0, Apply(xi, start), camera, *fields[coarse_level],
                               options.gate_coarse_px, options, rs);
    candidates.push_back(r.pose);
    if (r.final_cost < best_cost) best_cost = r.final_cost, best = r.pose;
  }
  record("seed", best);
  result.time_search_ms = MsSince(t_search);

  // With intensity, the photometric score on a blurred level picks among the
  // seeds and the start and moves the best one, rotation only for the same
  // reason as above.
  const auto t_nid_coarse = Clock::now();
  const int lc = std::min(2, nid_pyr.num_levels() - 1);
  const int lw = nid_pyr.num_levels() - 1;
  const int l1 = std::min(1, nid_pyr.num_levels() - 1);
  NidSearchSetup bounds;
  bounds.unit_m = unit_m;
  bounds.start = &start;
  bounds.max_rot_deg = 1.5 * options.search_rotation_deg + 0.5;
  bounds.max_centre_m = 1.5 * options.search_translation_m + 0.05;
  if (use_nid && options.wide_search_deg > 0) {
    // Rotation about the camera centre leaves the visibility unchanged, so
    // one linearized sample set serves the whole grid.
    const NidLinearSet wide = Linearize(ctx, Subsample(s0, options.wide_samples), start);
    const double step = options.wide_step_deg;
    const int n = static_cast<int>(std::floor(options.wide_search_deg / step + 1e-9));
    std::vector<std::pair<double, Eigen::Vector3d>> grid;
    for (int i = -n; i <= n; ++i)
      for (int j = -n; j <= n; ++j)
        for (int k = -n; k <= n; ++k) {
          const Eigen::Vector3d w(i * step, j * step, k * step);
          const double xi[6] = {w[0] * M_PI / 180, w[1] * M_PI / 180, w[2] * M_PI / 180, 0, 0, 0};
          grid.emplace_back(NidAt(&ctx, wide, Apply(xi, start), lw), w);
        }
    std::sort(grid.begin(), grid.end(),
              [](const auto& a, const auto& b) { return a.first < b.first; });
    std::vector<Eigen::Vector3d> picked;
    std::vector<std::pair<double, Pose>> polished;
    NidSearchSetup st = bounds;
    st.level = std::max(0, lw - 1);
    st.translation = false;
    st.step = 0.5 * step, st.min_step = 0.1;
    st.max_evaluations = 80;
    for (const auto& g : grid) {
      bool far = true;
      for (const auto& q : picked) far &= (q - g.second).lpNorm<Eigen::Infinity>() > 1.5 * step;
      if (!far) continue;
      picked.push_back(g.second);
      const double xi[6] = {
          g.second[0] * M_PI / 180, g.second[1] * M_PI / 180, g.second[2] * M_PI / 180, 0, 0, 0};
      double v;
      const Pose P = NidSearch(&ctx, wide, Apply(xi, start), st, &v);
      polished.emplace_back(v, P);
      if (static_cast<int>(picked.size()) >= options.wide_candidates) break;
    }
    // Only the best few join the seeds: each costs a full multi-start polish.
    std::sort(polished.begin(), polished.end(),
              [](const auto& a, const auto& b) { return a.first < b.first; });
    for (size_t k = 0; k < polished.size() && static_cast<int>(k) < options.wide_keep; ++k)
      candidates.push_back(polished[k].second);
    if (!polished.empty()) record("wide", polished[0].second);
  }
  if (use_nid) {
    const NidSamples sc = Subsample(s0, options.nid_coarse_samples);
    double best_nid = NidAt(&ctx, sc, start, lc);
    best = start;
    for (const Pose& c : candidates) {
      const double v = NidAt(&ctx, sc, c, lc);
      if (v < best_nid) best_nid = v, best = c;
    }
    NidSearchSetup st = bounds;
    st.level = lc;
    st.translation = false;
    st.step = 1.0, st.min_step = 0.1;
    st.max_evaluations = 150;
    best = NidSearch(&ctx, sc, best, st, &best_nid);
    record("nidc", best);
  }
  result.time_nid_ms += MsSince(t_nid_coarse);

  // Coarse to fine with shrinking gates. The LiDAR edges are re-extracted
  // (re-culled) only when the pose has moved enough to change them.
  const auto t_refine = Clock::now();
  const double gates[3] = {options.gate_coarse_px, options.gate_mid_px, options.gate_fine_px};
  Pose T = best;
  const Eigen::Vector3d c_start = -start.R.transpose() * start.t;
  RefineOut last;
  EdgeSet edges = e0;
  Pose extracted_at = start;
  // Extraction is the costliest step; a move below ~0.3 deg changes few edges.
  auto update_edges = [&](const Pose& P) {
    if (RotationDeg(P, extracted_at) > 0.3 || CentreDistance(P, extracted_at) > 0.05) {
      edges = Extract(scene, camera, P, lo);
      extracted_at = P;
    }
  };
  for (int stage = 0; stage < 3; ++stage) {
    const int level = StageLevel(gates[stage], levels);
    for (int it = 0; it < options.outer_iterations; ++it) {
      update_edges(T);
      if (static_cast<int>(edges.size()) < min_edge_points) break;
      RefineSetup rs;
      rs.rotation_only = stage == 0;
      rs.want_hessian = stage == 2;
      rs.c_start = c_start;
      last = Refine(edges, T, camera, *fields[level], gates[stage], options, rs);
      const double drot = RotationDeg(last.pose, T), dpos = CentreDistance(last.pose, T);
      T = last.pose;
      if (drot < 0.05 && dpos < 0.005) break;
    }
    record(stage == 0 ? "e0" : stage == 1 ? "e1" : "e2", T);
  }
  result.time_refine_ms = MsSince(t_refine);

  // Photometric polish, which is more accurate than the edges (it uses every
  // visible point, and edges carry the half-spacing offset of the boundary
  // points): from whichever of the start, the photometric search and the
  // edge result has the lowest NID, on the half and then the full level,
  // with the samples linearized around the edge result.
  const auto t_nid_fine = Clock::now();
  bool ambiguous = false;
  std::string ambiguity;
  if (use_nid) {
    const NidSamples sf = Collect(&ctx, T, options.nid_samples);
    const NidLinearSet fine = Linearize(ctx, Subsample(sf, options.nid_fine_samples), T);
    const NidLinearSet half = Linearize(ctx, Subsample(sf, options.nid_coarse_samples), T);
    // Multi-start: every basin found so far is polished on the half level
    // and the lowest NID wins; a distinct basin scoring almost as well makes
    // the result ambiguous.
    std::vector<Pose> starts = candidates;
    starts.push_back(start);
    starts.push_back(best);
    starts.push_back(T);
    NidSearchSetup st = bounds;
    // The polish minimizes NID plus a share of the edge score: on a sparse
    // real scan the NID's basin is flat and its floor biased by a few tenths
    // of a degree (from the reference the NID alone walks 0.4 deg away to a
    // lower value), and the edges, whose errors are of another kind, pull
    // against that. The share follows how well the edges fit at the edge
    // result: on a scan whose intensity edges are mostly texture (few of
    // them on an image edge) the NID is left alone.
    FastEdgeScore fast_edges;
    double edge_trust = 0;
    if (options.nid_edge_weight > 0 || options.nid_fine_edge_weight > 0) {
      const double inl =
          Chamfer(edges, T, camera, full, kScoreClip, options.inlier_gate_px).inlier_fraction;
      edge_trust = std::clamp((inl - options.edge_trust_inliers[0]) /
                                  (options.edge_trust_inliers[1] - options.edge_trust_inliers[0]),
                              0.0, 1.0);
      // An even subset: the mean distance is as well estimated from ~2000
      // points, and the term is evaluated with every NID of the polish.
      const double stride = std::max(1.0, static_cast<double>(edges.size()) / 2000.0);
      for (double k = 0; k < edges.size(); k += stride)
        fast_edges.local.push_back(edges.local[static_cast<size_t>(k)].cast<float>());
      fast_edges.level = &pyramid.level(0);
      fast_edges.clip = static_cast<float>(kScoreClip);
      st.edges = &fast_edges;
    }
    st.edge_weight = options.nid_edge_weight * edge_trust;
    st.level = l1;
    st.step = 0.25, st.min_step = 0.04;
    st.max_evaluations = 120;
    std::vector<std::pair<double, Pose>> polished;
    for (const Pose& c : starts) {
      bool dup = false;
      for (const auto& q : polished) dup |= RotationDeg(q.second, c) < 0.05;
      if (dup) continue;
      double vc;
      const Pose P = NidSearch(&ctx, half, c, st, &vc);
      // Ranked (and tested for ambiguity) by the NID alone: the edge term
      // moves the poses, but counting it in the ranking too would separate
      // distinct basins that the photometric score cannot tell apart, and the
      // ambiguity guard would stop seeing them.
      if (st.edge_weight > 0) vc = NidAt(&ctx, half, P, l1);
      polished.emplace_back(vc, P);
    }
    std::sort(polished.begin(), polished.end(),
              [](const auto& x, const auto& y) { return x.first < y.first; });
    const double v_best = polished[0].first;
    // NID differences below ambiguity_nid are within the photometric score's
    // noise: on a sparse real scan, whose reflectivity correlates only weakly
    // with the image gray, the polish from different starts scatters along
    // the flat bottom of the basin, and which of them scores lowest is
    // chance. The other modality breaks such ties: of the poses within
    // ambiguity_nid of the best, the one with the lowest edge score wins
    // (edges extracted at the edge result; every candidate is near it). Where
    // the photometric minimum is clear, as on a dense map, no other pose is
    // within the band and this changes nothing.
    size_t pick = 0;
    double pick_edge =
        Chamfer(edges, polished[0].second, camera, full, kScoreClip, options.inlier_gate_px)
            .mean_clipped;
    for (size_t k = 1; k < polished.size(); ++k) {
      if (!(polished[k].first - v_best < options.ambiguity_nid)) break;
      const double e =
          Chamfer(edges, polished[k].second, camera, full, kScoreClip, options.inlier_gate_px)
              .mean_clipped;
      if (e < pick_edge) pick = k, pick_edge = e;
    }
    double v = polished[pick].first;
    T = polished[pick].second;
    const double ambiguity_px =
        std::max(options.ambiguity_px,
                 0.5 * (camera.fx + camera.fy) * std::tan(options.ambiguity_deg * M_PI / 180));
    for (size_t k = 0; k < polished.size(); ++k) {
      if (k == pick) continue;
      // Apart in the image, not in parameters: rotation and translation
      // trade off along a shallow valley of one basin.
      const double dpx = SampleDisplacement(half.lin, T, polished[k].second);
      if (!(dpx > ambiguity_px && polished[k].first - v_best < options.ambiguity_nid)) continue;
      // A distant photometric tie is ambiguous only if the edges cannot
      // tell the two apart either: a clearly worse edge score (by the
      // min_edge_gain that a large move must earn) settles it.
      const double e =
          Chamfer(edges, polished[k].second, camera, full, kScoreClip, options.inlier_gate_px)
              .mean_clipped;
      if (e < pick_edge * (1 + options.min_edge_gain)) {
        ambiguous = true;
        std::ostringstream m;
        m << "ambiguous: two poses " << dpx << " px apart score NID " << v << " and "
          << polished[k].first << ", edge score " << pick_edge << " and " << e;
        ambiguity = m.str();
        break;
      }
    }
    record("nidm", T);
    st.level = 0;
    st.step = 0.04, st.min_step = 0.005;
    st.max_evaluations = 300;
    st.edge_weight = options.nid_fine_edge_weight * edge_trust;
    T = NidSearch(&ctx, fine, T, st, &v);
    record("nidf", T);
  }
  result.time_nid_ms += MsSince(t_nid_fine);
  result.nid_evaluations = ctx.evaluations;
  result.nid_reused = ctx.reused;

  if (!guards) {
    result.world_from_camera = ToWorldFromCamera(T, scene.origin);
    result.time_ms = MsSince(t_start);
    return result;
  }
  update_edges(T);
  const EdgeSet& e_final = edges;
  const ChamferStats after = Chamfer(e_final, T, camera, full, kScoreClip, options.inlier_gate_px);
  result.score_after = after.mean_clipped;
  result.inlier_fraction = after.inlier_fraction;

  // Conditioning of the final problem, translation in radian equivalents.
  std::vector<double> depths;
  for (const auto& p : e_final.local) depths.push_back((T.R * p + T.t).z());
  double z_med = 10.0;
  if (!depths.empty()) {
    std::nth_element(depths.begin(), depths.begin() + depths.size() / 2, depths.end());
    z_med = std::max(1.0, depths[depths.size() / 2]);
  }
  Eigen::Matrix<double, 6, 6> D = Eigen::Matrix<double, 6, 6>::Identity();
  D.diagonal().tail<3>().setConstant(z_med);
  const Eigen::Matrix<double, 6, 6> Hs = D * last.H * D;
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 6, 6>> eig(Hs);
  const double lmax = eig.eigenvalues()[5], lmin = eig.eigenvalues()[0];
  result.condition = lmax > 0 ? std::max(0.0, lmin) / lmax : 0.0;

  if (use_nid) {
    // Both sample sets (visible at the start, visible at the end) must agree
    // that the photometric score improved.
    const NidSamples s_end = Collect(&ctx, T, options.nid_samples);
    result.nid_after = NidAt(&ctx, s_end, T, 0);
    const double before_end = NidAt(&ctx, s_end, start, 0);
    const double after_start = NidAt(&ctx, s0, T, 0);
    const double gain = std::min(before_end - result.nid_after, result.nid_before - after_start);
    const double moved = RotationDeg(T, start) + CentreDistance(T, start) / unit_m;
    const double need = moved < 0.1 ? -1e-4 : options.min_nid_gain;
    if (!(gain >= need)) {
      std::ostringstream s;
      s << "photometric score (NID) did not improve: " << result.nid_before << " -> "
        << result.nid_after << " (gain " << gain << " < " << need << ")";
      return reject(s.str());
    }
  }
  if (ambiguous) return reject(ambiguity);
  // Without the photometric check the edges alone must be convincing:
  // depth edges of repeated structure (windows, poles) also fit well a few
  // degrees away.
  const double min_inliers =
      use_nid ? options.min_inlier_fraction : options.edge_only_min_inlier_fraction;
  const int min_edges = result.sparse ? options.sparse_min_edge_points
                        : use_nid     ? options.min_edge_points
                                      : options.edge_only_min_edge_points;
  // With the photometric check, edge points that land on image edges clearly
  // more often than at the start also pass: in a cluttered image the fraction
  // stays low at the right pose (the agreement guard checks such results).
  const bool inliers_grew =
      use_nid && result.inlier_fraction >= options.inlier_growth * before.inlier_fraction;
  if (!result.sparse && !(result.inlier_fraction >= min_inliers) && !inliers_grew) {
    std::ostringstream m;
    m << "too few edge points on image edges at the refined pose: " << result.inlier_fraction
      << (use_nid ? "" : " (no intensity: needs ") << (use_nid ? "" : std::to_string(min_inliers))
      << (use_nid ? "" : ")");
    return reject(m.str());
  }
  if (static_cast<int>(e_final.size()) < min_edges)
    return reject("too few edges at the refined pose: " + std::to_string(e_final.size()) +
                  (use_nid ? "" : " (no intensity: needs " + std::to_string(min_edges) + ")"));
  // A move of under ~1 px re-extracts nearly the same edges, so their score
  // only differs by which boundary points were picked: noise, not evidence.
  const bool tiny_move = RotationDeg(T, start) < 0.06 && CentreDistance(T, start) < 0.01;
  const double moved_units = RotationDeg(T, start) + CentreDistance(T, start) / unit_m;
  const double need_gain = options.min_edge_gain * std::clamp((moved_units - 1.5) / 1.5, 0.0, 1.0);
  const double score_tol = tiny_move ? 0.05 : 1e-3 - need_gain;
  if (!(result.score_after <= result.score_before * (1 + score_tol) + 1e-6)) {
    std::ostringstream s;
    s << "cost did not improve: " << result.score_before << " -> " << result.score_after;
    return reject(s.str());
  }
  if (!(result.condition >= options.min_condition)) {
    std::ostringstream s;
    const auto v = eig.eigenvectors().col(0);
    s << "ill-conditioned: eigenvalue ratio " << result.condition << ", weakest direction [rot "
      << v[0] << " " << v[1] << " " << v[2] << ", trans " << v[3] << " " << v[4] << " " << v[5]
      << "]";
    return reject(s.str());
  }
  const double moved_deg = RotationDeg(T, start), moved_m = CentreDistance(T, start);
  if (moved_deg > 1.5 * options.search_rotation_deg + 0.5 ||
      moved_m > 1.5 * options.search_translation_m + 0.05) {
    std::ostringstream s;
    s << "left the search region: " << moved_deg << " deg, " << moved_m << " m";
    return reject(s.str());
  }
  result.refined = true;
  result.method = AlignMethod::kEdges;
  result.reason.clear();
  result.world_from_camera = ToWorldFromCamera(T, scene.origin);
  result.reprojection_error_px = after.inlier_rms;
  result.time_ms = MsSince(t_start);
  return result;
}

// Weak evidence: a sparse scene, or edges that mostly miss the image's edges.
bool EvidenceIsWeak(const AlignResult& r, const AlignOptions& options) {
  return r.sparse || r.inlier_fraction < options.min_inlier_fraction;
}

// The start turned by `deg` about the k-th tetrahedral axis of the camera
// frame, so that the extra starts surround the coarse pose evenly.
Rigid3d TurnedStart(const Rigid3d& world_from_camera, int k, double deg) {
  static const double kAxes[4][3] = {{1, 1, 1}, {1, -1, -1}, {-1, 1, -1}, {-1, -1, 1}};
  const Eigen::Vector3d axis =
      Eigen::Vector3d(kAxes[k % 4][0], kAxes[k % 4][1], kAxes[k % 4][2]).normalized();
  Rigid3d out = world_from_camera;
  out.rotation =
      (world_from_camera.rotation * Eigen::Quaterniond(Eigen::AngleAxisd(deg * M_PI / 180, axis)))
          .normalized();
  return out;
}

double AngleBetweenDeg(const Rigid3d& a, const Rigid3d& b) {
  return Eigen::AngleAxisd(a.rotation * b.rotation.inverse()).angle() * 180.0 / M_PI;
}

// Mean of nearby poses: normalized quaternion sum (signs aligned with the
// first) and mean centre.
Rigid3d MeanPose(const std::vector<Rigid3d>& poses) {
  Eigen::Vector4d q_sum = Eigen::Vector4d::Zero();
  Eigen::Vector3d t_sum = Eigen::Vector3d::Zero();
  for (const Rigid3d& p : poses) {
    Eigen::Vector4d q = p.rotation.coeffs();
    if (q.dot(poses[0].rotation.coeffs()) < 0) q = -q;
    q_sum += q;
    t_sum += p.translation;
  }
  Eigen::Quaterniond mean;
  mean.coeffs() = q_sum.normalized();
  return Rigid3d(mean, t_sum / static_cast<double>(poses.size()));
}

// Multi-start agreement: the estimator, run again from starts around the
// coarse pose, must end near the accepted pose. On a sparse scan whose
// scores are flat, runs from nearby starts scatter by degrees and the image
// stays coarse; a real basin pulls them together. Measured on the OS-64 and
// VLP-16 tuning frames: every result made worse than its start scattered by
// more than agreement_tol_deg.
void CheckAgreement(const Scene& scene, const Camera& camera,
                    const Rigid3d& coarse_world_from_camera, const ImageView& image,
                    const AlignOptions& options, AlignResult* r) {
  std::ostringstream spread;
  int agree = 0;
  std::vector<Rigid3d> agreeing = {r->world_from_camera};
  for (int k = 0; k < options.agreement_starts; ++k) {
    const AlignResult q = AlignFromStart(
        scene, camera, TurnedStart(coarse_world_from_camera, k, options.agreement_turn_deg), image,
        options, /*guards=*/false);
    const double d = AngleBetweenDeg(q.world_from_camera, r->world_from_camera);
    r->agreement_spread_deg = std::max(r->agreement_spread_deg, d);
    if (d <= options.agreement_tol_deg) {
      ++agree;
      agreeing.push_back(q.world_from_camera);
    }
    spread << (k ? ", " : "") << d;
  }
  r->agreement_runs = options.agreement_starts;
  if (agree >= options.agreement_min_agree && options.agreement_starts > 0) {
    r->world_from_camera = MeanPose(agreeing);
    return;
  }
  std::ostringstream m;
  m << "weak evidence (" << (r->sparse ? "sparse scene, " : "") << r->edge_points
    << " edge points, " << r->inlier_fraction << " on image edges) and only " << agree << " of "
    << options.agreement_starts << " starts turned " << options.agreement_turn_deg
    << " deg end within " << options.agreement_tol_deg << " deg of it (need "
    << options.agreement_min_agree << "; " << (options.agreement_starts ? spread.str() : "none")
    << " deg)";
  r->refined = false;
  r->method = AlignMethod::kNone;
  r->reason = m.str();
  r->world_from_camera = coarse_world_from_camera;
}

}  // namespace

AlignResult AlignImage(const Scene& scene, const Camera& camera,
                       const Rigid3d& coarse_world_from_camera, const ImageView& image,
                       const AlignOptions& options) {
  options.Validate();
  const auto t0 = Clock::now();
  AlignResult r =
      AlignFromStart(scene, camera, coarse_world_from_camera, image, options, /*guards=*/true);
  if (r.refined && r.method == AlignMethod::kEdges && EvidenceIsWeak(r, options)) {
    CheckAgreement(scene, camera, coarse_world_from_camera, image, options, &r);
    r.time_ms = MsSince(t0);
  }
  return r;
}

}  // namespace limner
