#include "engine/core/camera.h"

#include <Eigen/LU>
#include <algorithm>

#include "engine/core/check.h"

namespace limner {

const char* DistortionModelName(DistortionModel model) {
  switch (model) {
    case DistortionModel::kPlumbBob:
      return "plumb_bob";
    case DistortionModel::kRationalPolynomial:
      return "rational_polynomial";
    case DistortionModel::kEquidistant:
      return "equidistant";
  }
  return "unknown";
}

namespace {

double DistortedRadius(const Camera& cam, double r) {
  double xd, yd;
  DistortNormalized(cam.model, cam.dist.data(), r, 0.0, &xd, &yd);
  return xd;
}

}  // namespace

void Camera::Finalize() {
  LIMNER_CHECK(width > 0 && height > 0, "camera '" << name << "': image_width and image_height "
                                                   << "must be positive, got " << width << "x"
                                                   << height);
  LIMNER_CHECK(std::isfinite(fx) && std::isfinite(fy) && fx > 0 && fy > 0,
               "camera '" << name << "': camera_matrix focal lengths must be positive and finite");
  LIMNER_CHECK(std::isfinite(cx) && std::isfinite(cy),
               "camera '" << name << "': camera_matrix principal point is not finite");
  for (double d : dist)
    LIMNER_CHECK(std::isfinite(d), "camera '" << name << "': distortion_coefficients hold NaN/inf");

  // The image corner farthest from the principal point bounds the useful
  // field of view; walk the radial profile out to 1.5x that radius in the
  // distorted domain and stop where it stops increasing.
  const double corner_u = std::max(cx, width - cx), corner_v = std::max(cy, height - cy);
  const double target_rd = 1.5 * std::hypot(corner_u / fx, corner_v / fy);
  // The equidistant model maps at most to theta = pi/2; cap the undistorted radius.
  const double r_limit = model == DistortionModel::kEquidistant ? 1e3 : 20.0;
  const int kSteps = 4000;
  double prev = 0, r_max = r_limit;
  for (int i = 1; i <= kSteps; ++i) {
    const double r = r_limit * i / kSteps;
    const double rd = DistortedRadius(*this, r);
    if (rd <= prev) {
      r_max = r_limit * (i - 1) / kSteps;
      break;
    }
    prev = rd;
    if (rd > target_rd) {
      r_max = r;
      break;
    }
  }
  max_r2 = r_max * r_max;
}

Eigen::Vector2d Camera::Undistort(const Eigen::Vector2d& xyd) const {
  // Newton on the 2D distortion map with a numeric Jacobian: robust for all
  // three models within max_r2, a few iterations to 1e-12.
  Eigen::Vector2d xy = xyd;
  for (int it = 0; it < 30; ++it) {
    double fxv, fyv;
    DistortNormalized(model, dist.data(), xy.x(), xy.y(), &fxv, &fyv);
    const Eigen::Vector2d f(fxv - xyd.x(), fyv - xyd.y());
    if (f.squaredNorm() < 1e-24) break;
    const double h = 1e-7;
    double ax, ay, bx, by;
    DistortNormalized(model, dist.data(), xy.x() + h, xy.y(), &ax, &ay);
    DistortNormalized(model, dist.data(), xy.x(), xy.y() + h, &bx, &by);
    Eigen::Matrix2d J;
    J << (ax - fxv) / h, (bx - fxv) / h, (ay - fyv) / h, (by - fyv) / h;
    xy -= J.inverse() * f;
  }
  return xy;
}

Eigen::Vector3d Camera::PixelToRay(const Eigen::Vector2d& uv) const {
  const Eigen::Vector2d xy = Undistort(Eigen::Vector2d((uv.x() - cx) / fx, (uv.y() - cy) / fy));
  return Eigen::Vector3d(xy.x(), xy.y(), 1.0);
}

}  // namespace limner
