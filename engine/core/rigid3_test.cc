#include "engine/core/rigid3.h"

#include <gtest/gtest.h>

#include <random>
#include <vector>

namespace limner {
namespace {

using Vector6d = Eigen::Matrix<double, 6, 1>;

Eigen::Quaterniond AxisAngle(double angle, const Eigen::Vector3d& axis) {
  return Eigen::Quaterniond(Eigen::AngleAxisd(angle, axis.normalized()));
}

void ExpectNear(const Rigid3d& a, const Rigid3d& b, double tol, const std::string& what = "") {
  EXPECT_LT(RotationDistanceDeg(a.rotation, b.rotation) * M_PI / 180.0, tol) << what;
  EXPECT_LT((a.translation - b.translation).norm(), tol)
      << what << ": " << a.translation.transpose() << " vs " << b.translation.transpose();
}

std::vector<Rigid3d> RandomPoses(int n, uint32_t seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::uniform_real_distribution<double> angle(-M_PI, M_PI);
  std::vector<Rigid3d> poses;
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector3d axis(normal(rng), normal(rng), normal(rng));
    const Eigen::Vector3d t(normal(rng) * 10, normal(rng) * 10, normal(rng) * 10);
    poses.emplace_back(AxisAngle(angle(rng), axis), t);
  }
  // Edge cases: identity, tiny and near-pi rotations.
  poses.emplace_back();
  poses.emplace_back(AxisAngle(1e-10, Eigen::Vector3d(1, 2, 3)), Eigen::Vector3d(1, -2, 0.5));
  poses.emplace_back(AxisAngle(3e-6, Eigen::Vector3d(-1, 0, 3)), Eigen::Vector3d(4, 0, 0));
  poses.emplace_back(AxisAngle(M_PI - 1e-6, Eigen::Vector3d(0, 1, 1)), Eigen::Vector3d(0, 3, 1));
  poses.emplace_back(AxisAngle(M_PI, Eigen::Vector3d(1, 0, 0)), Eigen::Vector3d(2, 3, 4));
  return poses;
}

TEST(Rigid3Test, ExpOfLogIsIdentity) {
  for (const Rigid3d& T : RandomPoses(200, 1)) ExpectNear(ExpSE3(LogSE3(T)), T, 1e-9);
}

TEST(Rigid3Test, LogOfExpIsIdentityBelowPi) {
  std::mt19937 rng(2);
  std::uniform_real_distribution<double> u(-1.5, 1.5);
  for (int i = 0; i < 200; ++i) {
    Vector6d xi;
    for (int k = 0; k < 6; ++k) xi[k] = u(rng);
    const Vector6d back = LogSE3(ExpSE3(xi));
    EXPECT_LT((back - xi).norm(), 1e-9) << xi.transpose();
  }
}

TEST(Rigid3Test, ExpOfPureTranslationAndPureRotation) {
  Vector6d xi = Vector6d::Zero();
  xi.head<3>() = Eigen::Vector3d(1, -2, 3);
  const Rigid3d t = ExpSE3(xi);
  EXPECT_LT((t.translation - Eigen::Vector3d(1, -2, 3)).norm(), 1e-15);
  EXPECT_NEAR(t.rotation.w(), 1.0, 1e-15);
  xi.setZero();
  xi.tail<3>() = Eigen::Vector3d(0, 0, M_PI / 2);
  const Rigid3d r = ExpSE3(xi);
  EXPECT_LT((r * Eigen::Vector3d(1, 0, 0) - Eigen::Vector3d(0, 1, 0)).norm(), 1e-15);
  EXPECT_LT(r.translation.norm(), 1e-15);
}

TEST(Rigid3Test, InterpolationEndpoints) {
  const std::vector<Rigid3d> poses = RandomPoses(20, 3);
  for (size_t i = 0; i + 1 < poses.size(); ++i) {
    const Rigid3d& a = poses[i];
    const Rigid3d& b = poses[i + 1];
    ExpectNear(InterpolateSE3(a, b, 0.0), a, 1e-12);
    ExpectNear(InterpolateSE3(a, b, 1.0), b, 1e-12);
    ExpectNear(InterpolateSE3(a, b, 1e-12), a, 1e-9);
    ExpectNear(InterpolateSE3(a, b, 1 - 1e-12), b, 1e-9);
  }
}

TEST(Rigid3Test, MidpointOfPureRotationIsHalfTheAngle) {
  const Eigen::Vector3d axis = Eigen::Vector3d(1, 2, -0.5).normalized();
  const Rigid3d a;
  const Rigid3d b(AxisAngle(1.4, axis), Eigen::Vector3d::Zero());
  const Rigid3d mid = InterpolateSE3(a, b, 0.5);
  const Eigen::AngleAxisd aa(mid.rotation);
  EXPECT_NEAR(aa.angle(), 0.7, 1e-12);
  EXPECT_LT((aa.axis() - axis).norm(), 1e-12);
  EXPECT_LT(mid.translation.norm(), 1e-12);
  // Also from a non-identity start: the relative rotation is halved.
  const Rigid3d c(AxisAngle(0.3, Eigen::Vector3d(0, 0, 1)), Eigen::Vector3d(1, 2, 3));
  const Rigid3d d(c.rotation * AxisAngle(1.0, axis), c.translation);
  const Rigid3d cd = InterpolateSE3(c, d, 0.5);
  EXPECT_NEAR(RotationDistanceDeg(c.rotation, cd.rotation), 0.5 * 180 / M_PI, 1e-9);
  EXPECT_NEAR(RotationDistanceDeg(cd.rotation, d.rotation), 0.5 * 180 / M_PI, 1e-9);
  EXPECT_LT((cd.translation - c.translation).norm(), 1e-12);
}

TEST(Rigid3Test, ConstantVelocityScrewMotionInterpolatesExactly) {
  // T(t) = T0 * Exp(t * xi) is a constant body-velocity screw motion: any two
  // samples interpolate to the exact intermediate pose.
  Vector6d xi;
  xi << 0.8, -0.3, 1.1, 0.2, -0.5, 0.9;
  const Rigid3d T0(AxisAngle(0.7, Eigen::Vector3d(1, 1, 0)), Eigen::Vector3d(10, -4, 2));
  auto at = [&](double t) { return T0 * ExpSE3(t * xi); };
  for (double s : {0.1, 0.25, 0.5, 0.9}) {
    const double ta = 0.2, tb = 1.7;
    ExpectNear(InterpolateSE3(at(ta), at(tb), s), at(ta + s * (tb - ta)), 1e-9);
  }
}

TEST(Rigid3Test, InverseAndComposition) {
  const std::vector<Rigid3d> poses = RandomPoses(30, 4);
  const Eigen::Vector3d p(0.3, -7, 2.5);
  for (size_t i = 0; i + 1 < poses.size(); ++i) {
    const Rigid3d& A = poses[i];
    const Rigid3d& B = poses[i + 1];
    ExpectNear(A * A.Inverse(), Rigid3d(), 1e-12);
    ExpectNear(A.Inverse() * A, Rigid3d(), 1e-12);
    EXPECT_LT(((A * B) * p - A * (B * p)).norm(), 1e-10);
    ExpectNear((A * B).Inverse(), B.Inverse() * A.Inverse(), 1e-10);
    EXPECT_LT((A.Inverse() * (A * p) - p).norm(), 1e-10);
    // p_a = R p_b + t.
    EXPECT_LT((A * p - (A.rotation.toRotationMatrix() * p + A.translation)).norm(), 1e-12);
  }
}

TEST(Rigid3Test, MatrixRoundTripAndRowMajorLayout) {
  const Rigid3d T(AxisAngle(0.4, Eigen::Vector3d(0, 1, 0)), Eigen::Vector3d(1, 2, 3));
  const Eigen::Matrix4d m = T.ToMatrix();
  ExpectNear(Rigid3d::FromMatrix(m), T, 1e-14);
  const std::array<double, 16> rm = T.ToRowMajor();
  EXPECT_EQ(rm[3], 1.0);
  EXPECT_EQ(rm[7], 2.0);
  EXPECT_EQ(rm[11], 3.0);
  EXPECT_EQ(rm[15], 1.0);
  EXPECT_EQ(rm[12], 0.0);
  EXPECT_DOUBLE_EQ(rm[2], m(0, 2));
  EXPECT_DOUBLE_EQ(rm[8], m(2, 0));
  EXPECT_NEAR(rm[2], std::sin(0.4), 1e-15);
}

TEST(Rigid3Test, FromMatrixOrthonormalizesNoisyRotations) {
  const Rigid3d T(AxisAngle(1.1, Eigen::Vector3d(1, -1, 2)), Eigen::Vector3d(-1, 0, 5));
  Eigen::Matrix4d m = T.ToMatrix();
  m.topLeftCorner<3, 3>() += 1e-4 * Eigen::Matrix3d::Random();
  const Rigid3d back = Rigid3d::FromMatrix(m);
  EXPECT_NEAR(back.rotation.norm(), 1.0, 1e-14);
  const Eigen::Matrix3d R = back.rotation.toRotationMatrix();
  EXPECT_LT((R.transpose() * R - Eigen::Matrix3d::Identity()).norm(), 1e-12);
  EXPECT_LT(RotationDistanceDeg(back.rotation, T.rotation), 0.05);
}

TEST(Rigid3Test, RotationDistanceAndPerturbation) {
  const Eigen::Quaterniond a = AxisAngle(0.2, Eigen::Vector3d(0, 0, 1));
  const Eigen::Quaterniond b = AxisAngle(0.5, Eigen::Vector3d(0, 0, 1));
  EXPECT_NEAR(RotationDistanceDeg(a, b), 0.3 * 180 / M_PI, 1e-10);
  // q and -q are the same rotation.
  EXPECT_NEAR(RotationDistanceDeg(a, Eigen::Quaterniond(-a.coeffs())), 0.0, 1e-6);

  const Rigid3d T(AxisAngle(0.9, Eigen::Vector3d(1, 0, 1)), Eigen::Vector3d(1, 2, 3));
  const Eigen::Vector3d rotvec(0.01, -0.02, 0.03);
  const Rigid3d P = PerturbCameraPose(T, rotvec, Eigen::Vector3d(0.1, 0, 0));
  // The rotation is applied in the camera frame: R' = R * Exp(rotvec).
  const Eigen::Quaterniond expected = T.rotation * AxisAngle(rotvec.norm(), rotvec);
  EXPECT_LT(RotationDistanceDeg(P.rotation, expected), 1e-10);
  EXPECT_NEAR(RotationDistanceDeg(P.rotation, T.rotation), rotvec.norm() * 180 / M_PI, 1e-10);
  EXPECT_LT((P.translation - Eigen::Vector3d(1.1, 2, 3)).norm(), 1e-15);
}

TEST(Rigid3Test, ConstructorNormalizesTheQuaternion) {
  const Rigid3d T(Eigen::Quaterniond(2, 0, 0, 0), Eigen::Vector3d::Zero());
  EXPECT_NEAR(T.rotation.norm(), 1.0, 1e-15);
}

}  // namespace
}  // namespace limner
