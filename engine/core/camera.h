// Pinhole camera with the three ROS camera_info distortion models. Points are
// projected through the distortion model exactly (images stay distorted).
#pragma once

#include <Eigen/Core>
#include <array>
#include <cmath>
#include <limits>
#include <string>

namespace limner {

enum class DistortionModel { kPlumbBob, kRationalPolynomial, kEquidistant };

const char* DistortionModelName(DistortionModel model);

// Applies the distortion to normalized coordinates (x, y) = (X/Z, Y/Z).
// Coefficients follow OpenCV's order: plumb_bob and rational_polynomial use
// k1 k2 p1 p2 k3 k4 k5 k6 (missing ones are zero); equidistant uses k1..k4 of
// cv::fisheye. Templated so Ceres can differentiate through it.
template <typename T>
void DistortNormalized(DistortionModel model, const double* d, const T& x, const T& y, T* xd,
                       T* yd) {
  if (model == DistortionModel::kEquidistant) {
    const T r2 = x * x + y * y;
    if (r2 < T(1e-16)) {
      *xd = x;
      *yd = y;
      return;
    }
    using std::atan;
    using std::sqrt;
    const T r = sqrt(r2);
    const T theta = atan(r);
    const T t2 = theta * theta;
    const T theta_d = theta * (T(1) + t2 * (T(d[0]) + t2 * (T(d[1]) + t2 * (T(d[2]) + t2 * T(d[3])))));
    const T scale = theta_d / r;
    *xd = x * scale;
    *yd = y * scale;
    return;
  }
  const T r2 = x * x + y * y;
  const T r4 = r2 * r2;
  const T r6 = r4 * r2;
  const T num = T(1) + T(d[0]) * r2 + T(d[1]) * r4 + T(d[4]) * r6;
  const T den = T(1) + T(d[5]) * r2 + T(d[6]) * r4 + T(d[7]) * r6;
  const T radial = num / den;
  const T p1 = T(d[2]);
  const T p2 = T(d[3]);
  *xd = x * radial + T(2) * p1 * x * y + p2 * (r2 + T(2) * x * x);
  *yd = y * radial + p1 * (r2 + T(2) * y * y) + T(2) * p2 * x * y;
}

struct Camera {
  std::string name;
  int width = 0;
  int height = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0;
  DistortionModel model = DistortionModel::kPlumbBob;
  std::array<double, 8> dist{};  // zero-padded coefficients

  // Squared normalized radius beyond which the distortion polynomial is no
  // longer monotonic or leaves the image: points farther out are rejected so
  // that a folding polynomial cannot map them back into the picture.
  double max_r2 = std::numeric_limits<double>::infinity();

  // Validates the fields (throws limner::Error naming the field) and computes
  // max_r2. Call once after filling the struct.
  void Finalize();

  // Projects a point in the camera (optical) frame. Returns false behind the
  // camera or outside the model's valid radius; uv may still lie outside the
  // image, check InImage().
  template <typename T>
  bool Project(const T* p_cam, T* uv) const {
    if (!(p_cam[2] > T(1e-6))) return false;
    const T x = p_cam[0] / p_cam[2];
    const T y = p_cam[1] / p_cam[2];
    if (!(x * x + y * y < T(max_r2))) return false;
    T xd, yd;
    DistortNormalized(model, dist.data(), x, y, &xd, &yd);
    uv[0] = T(fx) * xd + T(cx);
    uv[1] = T(fy) * yd + T(cy);
    return true;
  }

  bool Project(const Eigen::Vector3d& p_cam, Eigen::Vector2d* uv) const {
    return Project(p_cam.data(), uv->data());
  }

  bool InImage(const Eigen::Vector2d& uv, double margin = 0) const {
    return uv.x() >= margin && uv.y() >= margin && uv.x() <= width - 1 - margin &&
           uv.y() <= height - 1 - margin;
  }

  // Inverse of the distortion: the normalized ray (x, y, 1) through pixel uv.
  Eigen::Vector3d PixelToRay(const Eigen::Vector2d& uv) const;
  Eigen::Vector2d Undistort(const Eigen::Vector2d& xy_distorted) const;
};

}  // namespace limner
