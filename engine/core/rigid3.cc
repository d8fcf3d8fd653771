#include "engine/core/rigid3.h"

#include <cmath>

namespace limner {
namespace {

Eigen::Matrix3d Hat(const Eigen::Vector3d& v) {
  Eigen::Matrix3d m;
  m << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return m;
}

// Left Jacobian of SO(3) and its inverse, needed to map translation between
// se(3) coordinates and the group.
Eigen::Matrix3d LeftJacobianSO3(const Eigen::Vector3d& phi) {
  const double theta = phi.norm();
  const Eigen::Matrix3d W = Hat(phi);
  if (theta < 1e-8) return Eigen::Matrix3d::Identity() + 0.5 * W;
  const double t2 = theta * theta;
  return Eigen::Matrix3d::Identity() + (1 - std::cos(theta)) / t2 * W +
         (theta - std::sin(theta)) / (t2 * theta) * W * W;
}

Eigen::Matrix3d InverseLeftJacobianSO3(const Eigen::Vector3d& phi) {
  const double theta = phi.norm();
  const Eigen::Matrix3d W = Hat(phi);
  if (theta < 1e-8) return Eigen::Matrix3d::Identity() - 0.5 * W;
  const double half = 0.5 * theta;
  const double cot_term = (1.0 - half * std::cos(half) / std::sin(half)) / (theta * theta);
  return Eigen::Matrix3d::Identity() - 0.5 * W + cot_term * W * W;
}

}  // namespace

Eigen::Matrix4d Rigid3d::ToMatrix() const {
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  m.topLeftCorner<3, 3>() = rotation.toRotationMatrix();
  m.topRightCorner<3, 1>() = translation;
  return m;
}

std::array<double, 16> Rigid3d::ToRowMajor() const {
  const Eigen::Matrix4d m = ToMatrix();
  std::array<double, 16> out{};
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) out[r * 4 + c] = m(r, c);
  return out;
}

Rigid3d Rigid3d::FromMatrix(const Eigen::Matrix4d& m) {
  Eigen::Matrix3d R = m.topLeftCorner<3, 3>();
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(R, Eigen::ComputeFullU | Eigen::ComputeFullV);
  R = svd.matrixU() * svd.matrixV().transpose();
  if (R.determinant() < 0) {
    Eigen::Matrix3d U = svd.matrixU();
    U.col(2) *= -1;
    R = U * svd.matrixV().transpose();
  }
  return Rigid3d(Eigen::Quaterniond(R), m.topRightCorner<3, 1>());
}

Rigid3d ExpSE3(const Eigen::Matrix<double, 6, 1>& xi) {
  const Eigen::Vector3d rho = xi.head<3>();
  const Eigen::Vector3d phi = xi.tail<3>();
  const double theta = phi.norm();
  Eigen::Quaterniond q = theta < 1e-12 ? Eigen::Quaterniond::Identity()
                                       : Eigen::Quaterniond(Eigen::AngleAxisd(theta, phi / theta));
  return Rigid3d(q, LeftJacobianSO3(phi) * rho);
}

Eigen::Matrix<double, 6, 1> LogSE3(const Rigid3d& T) {
  Eigen::AngleAxisd aa(T.rotation.normalized());
  Eigen::Vector3d phi = aa.angle() * aa.axis();
  if (aa.angle() > M_PI) phi = (aa.angle() - 2 * M_PI) * aa.axis();
  Eigen::Matrix<double, 6, 1> xi;
  xi.head<3>() = InverseLeftJacobianSO3(phi) * T.translation;
  xi.tail<3>() = phi;
  return xi;
}

Rigid3d InterpolateSE3(const Rigid3d& a, const Rigid3d& b, double s) {
  if (s <= 0) return a;
  if (s >= 1) return b;
  Rigid3d rel = a.Inverse() * b;
  return a * ExpSE3(s * LogSE3(rel));
}

double RotationDistanceDeg(const Eigen::Quaterniond& a, const Eigen::Quaterniond& b) {
  return Eigen::AngleAxisd((a.conjugate() * b).normalized()).angle() * 180.0 / M_PI;
}

Rigid3d PerturbCameraPose(const Rigid3d& world_from_camera, const Eigen::Vector3d& rotvec_cam,
                          const Eigen::Vector3d& dposition_world) {
  const double angle = rotvec_cam.norm();
  Eigen::Quaterniond dq = angle < 1e-15
                              ? Eigen::Quaterniond::Identity()
                              : Eigen::Quaterniond(Eigen::AngleAxisd(angle, rotvec_cam / angle));
  return Rigid3d(world_from_camera.rotation * dq, world_from_camera.translation + dposition_world);
}

}  // namespace limner
