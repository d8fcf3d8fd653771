#include "engine/align/vertical_structure.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>
#include <unordered_map>

#include "engine/align/cell_key.h"
#include "engine/core/check.h"

namespace limner {

namespace {

constexpr double kMinDepthM = 1.0;

}  // namespace

void VerticalOptions::Validate() const {
  LIMNER_CHECK(cell_m > 0 && ground_cell_m > cell_m,
               "vertical cell_m must be > 0 and below ground_cell_m, got " << cell_m << " and "
                                                                           << ground_cell_m);
  LIMNER_CHECK(band_hi_m > band_lo_m && band_lo_m >= 0,
               "vertical band must satisfy 0 <= band_lo_m < band_hi_m, got " << band_lo_m << ", "
                                                                             << band_hi_m);
  LIMNER_CHECK(min_points >= 2, "vertical min_points must be >= 2, got " << min_points);
  LIMNER_CHECK(max_gap_m > 0 && max_ring_ratio >= 0 && keep_above_m >= 0,
               "vertical max_gap_m must be > 0 and max_ring_ratio, keep_above_m >= 0, got "
                   << max_gap_m << ", " << max_ring_ratio << ", " << keep_above_m);
  LIMNER_CHECK(stripe_px >= 3 && stripe_px % 2 == 1,
               "vertical stripe_px must be odd and >= 3, got " << stripe_px);
  LIMNER_CHECK(stripe_rows >= 1 && stripe_blur_px >= 0,
               "vertical stripe_rows must be >= 1 and stripe_blur_px >= 0, got "
                   << stripe_rows << ", " << stripe_blur_px);
  LIMNER_CHECK(min_segment_px > 2 && max_segment_tilt_deg > 0 && max_segment_tilt_deg < 45,
               "vertical segments: min_segment_px must be > 2 and max_segment_tilt_deg in (0, 45), "
               "got "
                   << min_segment_px << ", " << max_segment_tilt_deg);
  LIMNER_CHECK(segment_sigma > 0 && min_inliers >= 2,
               "vertical segment_sigma must be > 0 and min_inliers >= 2, got "
                   << segment_sigma << ", " << min_inliers);
}

std::vector<Eigen::Vector3d> SelectPolePoints(const Scene& scene, const Eigen::Vector3d& up_world,
                                              const VerticalOptions& o) {
  o.Validate();
  const Eigen::Vector3d up = up_world.normalized();
  const Eigen::Vector3d e1 = up.unitOrthogonal(), e2 = up.cross(e1);
  struct Column {
    std::vector<uint32_t> points;
    int64_t a, b;
  };
  std::unordered_map<int64_t, std::vector<float>> ground_heights;
  std::unordered_map<int64_t, Column> columns;
  std::vector<double> height(scene.size());
  auto coord = [](double v, double cell) { return static_cast<int64_t>(std::floor(v / cell)); };
  for (size_t i = 0; i < scene.size(); ++i) {
    const Eigen::Vector3d p = scene.origin + scene.positions[i].cast<double>();
    const double x = p.dot(e1), y = p.dot(e2);
    height[i] = p.dot(up);
    ground_heights[CellKey(coord(x, o.ground_cell_m), coord(y, o.ground_cell_m))].push_back(
        static_cast<float>(height[i]));
    const int64_t a = coord(x, o.cell_m), b = coord(y, o.cell_m);
    Column& c = columns[CellKey(a, b)];
    c.a = a, c.b = b;
    c.points.push_back(static_cast<uint32_t>(i));
  }
  std::unordered_map<int64_t, float> ground;
  for (auto& [key, h] : ground_heights) {
    std::nth_element(h.begin(), h.begin() + h.size() / 20, h.end());
    ground[key] = h[h.size() / 20];
  }
  // The lowest ground of the 3x3 big cells around: a column standing on a
  // kerb or in a hedge cell still measures from the road next to it.
  auto ground_at = [&](const Eigen::Vector3d& p) {
    const int64_t a = coord(p.dot(e1), o.ground_cell_m), b = coord(p.dot(e2), o.ground_cell_m);
    double g = std::numeric_limits<double>::infinity();
    for (int da = -1; da <= 1; ++da)
      for (int db = -1; db <= 1; ++db) {
        auto it = ground.find(CellKey(a + da, b + db));
        if (it != ground.end()) g = std::min<double>(g, it->second);
      }
    return g;
  };
  std::vector<Eigen::Vector3d> out;
  std::vector<double> band;
  for (const auto& [key, c] : columns) {
    const Eigen::Vector3d p0 = scene.origin + scene.positions[c.points[0]].cast<double>();
    const double g = ground_at(p0);
    band.clear();
    for (uint32_t i : c.points) {
      const double h = height[i] - g;
      if (h > o.band_lo_m && h < o.band_hi_m) band.push_back(h);
    }
    if (static_cast<int>(band.size()) < o.min_points) continue;
    std::sort(band.begin(), band.end());
    if (band.back() - band.front() < 0.6 * (o.band_hi_m - o.band_lo_m)) continue;
    bool gap = false;
    for (size_t k = 1; k < band.size() && !gap; ++k) gap = band[k] - band[k - 1] > o.max_gap_m;
    if (gap) continue;
    int ring = 0;
    for (int da = -2; da <= 2; ++da)
      for (int db = -2; db <= 2; ++db) {
        if (std::max(std::abs(da), std::abs(db)) != 2) continue;
        auto it = columns.find(CellKey(c.a + da, c.b + db));
        if (it == columns.end()) continue;
        for (uint32_t i : it->second.points) {
          const double h = height[i] - g;
          ring += h > o.band_lo_m && h < o.band_hi_m;
        }
      }
    if (ring > o.max_ring_ratio * band.size()) continue;
    for (uint32_t i : c.points) {
      const double h = height[i] - g;
      if (h > o.band_lo_m && h < o.band_hi_m + o.keep_above_m)
        out.push_back(scene.origin + scene.positions[i].cast<double>());
    }
  }
  return out;
}

void StripeImage::Build(const ImageView& image, const VerticalOptions& o) {
  o.Validate();
  const cv::Mat bgr(image.height, image.width, CV_8UC3, const_cast<uint8_t*>(image.data),
                    image.step);
  cv::Mat gray, white, black, sum, f;
  cv::cvtColor(bgr, gray, cv::COLOR_BGR2GRAY);
  const cv::Mat line = cv::getStructuringElement(cv::MORPH_RECT, cv::Size(o.stripe_px, 1));
  cv::morphologyEx(gray, white, cv::MORPH_TOPHAT, line);
  cv::morphologyEx(gray, black, cv::MORPH_BLACKHAT, line);
  cv::add(white, black, sum);
  sum.convertTo(f, CV_32F);
  // Averaging down the columns keeps what is vertical and long, not texture.
  cv::blur(f, f, cv::Size(3, o.stripe_rows));
  if (o.stripe_blur_px > 0) cv::GaussianBlur(f, f, cv::Size(0, 0), o.stripe_blur_px);
  cv::Scalar mean, sd;
  cv::meanStdDev(f, mean, sd);
  mean_ = mean[0];
  sd_ = std::max(1e-6, sd[0]);
  width_ = image.width;
  height_ = image.height;
  data_.assign(f.begin<float>(), f.end<float>());
}

double StripeImage::ZScore(const std::vector<Eigen::Vector3d>& world_points, const Camera& camera,
                           const Rigid3d& world_from_camera, int min_points) const {
  const Rigid3d camera_from_world = world_from_camera.Inverse();
  double sum = 0;
  int n = 0;
  for (const Eigen::Vector3d& w : world_points) {
    const Eigen::Vector3d p = camera_from_world * w;
    Eigen::Vector2d uv;
    if (p.z() <= kMinDepthM || !camera.Project(p, &uv)) continue;
    if (uv.x() < 0 || uv.y() < 0 || uv.x() > width_ - 2 || uv.y() > height_ - 2) continue;
    const int x = static_cast<int>(uv.x()), y = static_cast<int>(uv.y());
    const double fx = uv.x() - x, fy = uv.y() - y;
    const float* r0 = &data_[static_cast<size_t>(y) * width_ + x];
    const float* r1 = r0 + width_;
    sum += (1 - fy) * ((1 - fx) * r0[0] + fx * r0[1]) + fy * ((1 - fx) * r1[0] + fx * r1[1]);
    ++n;
  }
  return n >= min_points ? (sum / n - mean_) / sd_ : 0.0;
}

double ImageVertical::RollDeg() const {
  return std::atan2(down_camera.x(), down_camera.y()) * 180.0 / M_PI;
}

ImageVertical EstimateImageVertical(const ImageView& image, const Camera& camera,
                                    const VerticalOptions& o) {
  o.Validate();
  const cv::Mat bgr(image.height, image.width, CV_8UC3, const_cast<uint8_t*>(image.data),
                    image.step);
  cv::Mat gray;
  cv::cvtColor(bgr, gray, cv::COLOR_BGR2GRAY);
  std::vector<cv::Vec4f> lines;
  cv::createLineSegmentDetector(cv::LSD_REFINE_STD)->detect(gray, lines);
  // Each segment and the camera centre span a plane that a world-vertical
  // segment's direction lies in; the vertical is the direction closest to
  // lying in all of them. The planes come from undistorted rays, so lens
  // distortion does not bend the estimate.
  std::vector<Eigen::Vector3d> normals;
  std::vector<double> weight;
  const double max_tilt = std::tan(o.max_segment_tilt_deg * M_PI / 180.0);
  for (const cv::Vec4f& l : lines) {
    const Eigen::Vector2d a(l[0], l[1]), b(l[2], l[3]);
    const double len = (a - b).norm();
    if (len < o.min_segment_px) continue;
    if (std::fabs(a.x() - b.x()) > max_tilt * std::fabs(a.y() - b.y())) continue;
    const Eigen::Vector3d n = camera.PixelToRay(a).cross(camera.PixelToRay(b));
    if (n.norm() == 0) continue;
    normals.push_back(n.normalized());
    weight.push_back(len);
  }
  ImageVertical out;
  out.segments = static_cast<int>(normals.size());
  if (normals.size() < static_cast<size_t>(o.min_inliers)) return out;
  Eigen::Vector3d v = Eigen::Vector3d::UnitY();
  for (int it = 0; it < 20; ++it) {
    Eigen::Matrix3d M = Eigen::Matrix3d::Zero();
    for (size_t i = 0; i < normals.size(); ++i) {
      const double r = normals[i].dot(v) / o.segment_sigma;
      M += weight[i] / (1 + r * r) * normals[i] * normals[i].transpose();
    }
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(M);
    v = es.eigenvectors().col(0);
    if (v.y() < 0) v = -v;
  }
  for (const Eigen::Vector3d& n : normals) out.inliers += std::fabs(n.dot(v)) < 2 * o.segment_sigma;
  out.down_camera = v;
  out.valid = out.inliers >= o.min_inliers;
  return out;
}

double PoseRollDeg(const Rigid3d& world_from_camera, const Eigen::Vector3d& up_world) {
  const Eigen::Vector3d down = -(world_from_camera.rotation.inverse() * up_world);
  return std::atan2(down.x(), down.y()) * 180.0 / M_PI;
}

GroundPlane FitGroundPlane(const std::vector<Eigen::Vector3d>& ground,
                           const Eigen::Vector3d& hint) {
  GroundPlane plane;
  plane.up = hint.normalized();
  if (ground.empty()) return plane;
  std::vector<double> h;
  h.reserve(ground.size());
  for (const Eigen::Vector3d& p : ground) h.push_back(p.dot(plane.up));
  std::nth_element(h.begin(), h.begin() + h.size() / 2, h.end());
  plane.offset = -h[h.size() / 2];
  // A few rounds of PCA on the points within 15 cm of the plane: kerbs,
  // verges and low objects drop out.
  for (int it = 0; it < 8; ++it) {
    Eigen::Vector3d mu = Eigen::Vector3d::Zero();
    int count = 0;
    for (const Eigen::Vector3d& p : ground)
      if (std::fabs(plane.Height(p)) < 0.15) mu += p, ++count;
    if (count < 50) break;
    mu /= count;
    Eigen::Matrix3d C = Eigen::Matrix3d::Zero();
    for (const Eigen::Vector3d& p : ground)
      if (std::fabs(plane.Height(p)) < 0.15) C += (p - mu) * (p - mu).transpose();
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(C);
    plane.up = es.eigenvectors().col(0);
    if (plane.up.dot(hint) < 0) plane.up = -plane.up;
    plane.offset = -plane.up.dot(mu);
  }
  return plane;
}

}  // namespace limner
