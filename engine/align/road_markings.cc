#include "engine/align/road_markings.h"

#include <cmath>
#include <opencv2/imgproc.hpp>

#include "engine/core/check.h"

namespace limner {

namespace {
// Points nearer than this to the camera plane are behind or at the lens.
constexpr double kMinDepthM = 0.5;
}  // namespace

void MarkingOptions::Validate() const {
  LIMNER_CHECK(tophat_px >= 3 && tophat_px % 2 == 1,
               "markings tophat_px must be odd and >= 3, got " << tophat_px);
  LIMNER_CHECK(blur_px >= 0, "markings blur_px must be >= 0, got " << blur_px);
  LIMNER_CHECK(up_cos > 0 && up_cos <= 1, "markings up_cos must be in (0, 1], got " << up_cos);
  LIMNER_CHECK(below_m >= 0, "markings below_m must be >= 0, got " << below_m);
  LIMNER_CHECK(min_points >= 10, "markings min_points must be >= 10, got " << min_points);
  // The search starts at a quarter of its range: a smaller minimum step
  // leaves it nothing to do.
  LIMNER_CHECK(search_deg > 0 && search_min_step_deg > 0 && search_min_step_deg <= search_deg / 4,
               "markings search_min_step_deg must be in (0, search_deg / 4], got "
                   << search_min_step_deg << " with search_deg " << search_deg);
}

void MarkingImage::Build(const ImageView& image, const MarkingOptions& options) {
  options.Validate();
  const cv::Mat bgr(image.height, image.width, CV_8UC3, const_cast<uint8_t*>(image.data),
                    image.step);
  cv::Mat gray, tophat, f;
  cv::cvtColor(bgr, gray, cv::COLOR_BGR2GRAY);
  cv::morphologyEx(
      gray, tophat, cv::MORPH_TOPHAT,
      cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(options.tophat_px, options.tophat_px)));
  tophat.convertTo(f, CV_32F);
  if (options.blur_px > 0) cv::GaussianBlur(f, f, cv::Size(0, 0), options.blur_px);
  width_ = image.width;
  height_ = image.height;
  data_.assign(f.begin<float>(), f.end<float>());
}

bool FacesUp(const Eigen::Vector3f& normal, const Eigen::Vector3d& up, double up_cos) {
  const Eigen::Vector3d n = normal.cast<double>();
  const double length = n.norm();
  return length > 0 && std::fabs(n.dot(up)) >= up_cos * length;
}

MarkingPoints SelectMarkingPoints(const Scene& scene, const Rigid3d& world_from_camera,
                                  const MarkingOptions& options) {
  options.Validate();
  MarkingPoints out;
  if (scene.intensity.size() != scene.size() || scene.normals.size() != scene.size()) return out;
  // Camera y points down in the image, so -y is the camera's up.
  const Eigen::Vector3d up = world_from_camera.rotation * Eigen::Vector3d(0, -1, 0);
  const Eigen::Vector3d centre = world_from_camera.translation;
  for (size_t i = 0; i < scene.size(); ++i) {
    if (!FacesUp(scene.normals[i], up, options.up_cos)) continue;
    const Eigen::Vector3d p = scene.origin + scene.positions[i].cast<double>();
    if ((p - centre).dot(up) > -options.below_m) continue;
    out.world.push_back(p);
    out.intensity.push_back(scene.intensity[i]);
  }
  return out;
}

MarkingScore ScoreMarkings(const MarkingPoints& points, const Camera& camera,
                           const Rigid3d& world_from_camera, const MarkingImage& image,
                           const MarkingOptions& options) {
  options.Validate();
  MarkingScore s;
  const Rigid3d camera_from_world = world_from_camera.Inverse();
  double sx = 0, sy = 0, sxx = 0, syy = 0, sxy = 0;
  int n = 0;
  for (size_t i = 0; i < points.size(); ++i) {
    const Eigen::Vector3d p = camera_from_world * points.world[i];
    Eigen::Vector2d uv;
    if (p.z() <= kMinDepthM || !camera.Project(p, &uv)) continue;
    if (uv.x() < 0 || uv.y() < 0 || uv.x() > image.width() - 2 || uv.y() > image.height() - 2)
      continue;
    // Bilinear: the score must move smoothly for the search to converge.
    const int x = static_cast<int>(uv.x()), y = static_cast<int>(uv.y());
    const double fx = uv.x() - x, fy = uv.y() - y;
    const double v = (1 - fy) * ((1 - fx) * image.at(x, y) + fx * image.at(x + 1, y)) +
                     fy * ((1 - fx) * image.at(x, y + 1) + fx * image.at(x + 1, y + 1));
    const double u = points.intensity[i];
    sx += u;
    sy += v;
    sxx += u * u;
    syy += v * v;
    sxy += u * v;
    ++n;
  }
  s.points = n;
  if (n < options.min_points) return s;
  const double vx = sxx / n - (sx / n) * (sx / n), vy = syy / n - (sy / n) * (sy / n);
  if (vx <= 1e-12 || vy <= 1e-12) return s;
  s.ncc = (sxy / n - (sx / n) * (sy / n)) / std::sqrt(vx * vy);
  s.valid = true;
  return s;
}

MarkingOptimum OptimizeMarkingRotation(const MarkingPoints& points, const Camera& camera,
                                       const Rigid3d& start, const MarkingImage& image,
                                       const MarkingOptions& options) {
  options.Validate();
  const double k = M_PI / 180.0;
  Eigen::Vector3d w = Eigen::Vector3d::Zero();
  MarkingOptimum best{ScoreMarkings(points, camera, start, image, options), start};
  if (!best.score.valid) return best;
  // The score is smooth (blurred top-hat, bilinear) and, on the scenes
  // measured, single-peaked within a few tenths of a degree: a compass
  // search is enough and needs no derivatives.
  for (double step = options.search_deg / 4; step >= options.search_min_step_deg;) {
    bool moved = false;
    for (int axis = 0; axis < (options.search_roll ? 3 : 2); ++axis) {
      for (int sign = -1; sign <= 1; sign += 2) {
        Eigen::Vector3d c = w;
        c[axis] += sign * step;
        if (c.cwiseAbs().maxCoeff() > options.search_deg) continue;
        const Rigid3d pose = PerturbCameraPose(start, c * k, Eigen::Vector3d::Zero());
        const MarkingScore s = ScoreMarkings(points, camera, pose, image, options);
        if (s.valid && s.ncc > best.score.ncc) {
          best = {s, pose};
          w = c;
          moved = true;
        }
      }
    }
    if (!moved) step /= 2;
  }
  return best;
}

}  // namespace limner
