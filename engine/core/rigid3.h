// Rigid transform T_a_b: p_a = rotation * p_b + translation (SPEC conventions).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>

namespace limner {

struct Rigid3d {
  Eigen::Quaterniond rotation = Eigen::Quaterniond::Identity();
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();

  Rigid3d() = default;
  Rigid3d(const Eigen::Quaterniond& q, const Eigen::Vector3d& t) : rotation(q.normalized()), translation(t) {}

  Eigen::Vector3d operator*(const Eigen::Vector3d& p) const { return rotation * p + translation; }
  Rigid3d operator*(const Rigid3d& other) const {
    return Rigid3d(rotation * other.rotation, rotation * other.translation + translation);
  }
  Rigid3d Inverse() const {
    const Eigen::Quaterniond inv = rotation.conjugate();
    return Rigid3d(inv, -(inv * translation));
  }
  Eigen::Matrix4d ToMatrix() const;
  // Row-major 16 numbers, the SPEC's report layout.
  std::array<double, 16> ToRowMajor() const;
  static Rigid3d FromMatrix(const Eigen::Matrix4d& m);  // orthonormalizes the rotation
};

// se(3) exponential and logarithm; tangent layout [rho(3), phi(3)] with the
// rotation vector last, as in Sophus.
Rigid3d ExpSE3(const Eigen::Matrix<double, 6, 1>& xi);
Eigen::Matrix<double, 6, 1> LogSE3(const Rigid3d& T);

// Geodesic interpolation on SE(3): a(s) = a * Exp(s * Log(a^-1 b)), s in [0, 1].
Rigid3d InterpolateSE3(const Rigid3d& a, const Rigid3d& b, double s);

// Angle of the relative rotation, in degrees.
double RotationDistanceDeg(const Eigen::Quaterniond& a, const Eigen::Quaterniond& b);

// Small perturbation helper used by synth and tests: rotate by an axis-angle
// vector (radians) applied in the camera frame, then offset the position.
Rigid3d PerturbCameraPose(const Rigid3d& world_from_camera, const Eigen::Vector3d& rotvec_cam,
                          const Eigen::Vector3d& dposition_world);

}  // namespace limner
