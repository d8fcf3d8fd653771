#include "engine/align/alignment.h"

#include <gtest/gtest.h>

#include <cmath>

#include "engine/align/synthetic_scene.h"
#include "engine/core/check.h"

namespace limner {
namespace {

const SyntheticAlignScene& Street() {
  static const SyntheticAlignScene* s = [] {
    SyntheticAlignOptions o;
    return new SyntheticAlignScene(MakeSyntheticAlignScene(o));
  }();
  return *s;
}

double Deg(double rad) { return rad * 180.0 / M_PI; }

TEST(Alignment, RecoversAPerturbedPose) {
  const SyntheticAlignScene& s = Street();
  const Rigid3d start = PerturbCameraPose(
      s.world_from_camera, Eigen::Vector3d(1.2, -1.0, 1.1).normalized() * (2.0 * M_PI / 180),
      Eigen::Vector3d(0.06, -0.05, 0.06));
  ASSERT_GT(RotationDistanceDeg(start.rotation, s.world_from_camera.rotation), 1.9);
  const AlignResult r = AlignImage(s.scene, s.camera, start, s.view(), AlignOptions());
  EXPECT_EQ(r.status, "refined") << r.reason;
  EXPECT_TRUE(r.reason.empty());
  const double rot =
      RotationDistanceDeg(r.world_from_camera.rotation, s.world_from_camera.rotation);
  const double trans = (r.world_from_camera.translation - s.world_from_camera.translation).norm();
  EXPECT_LT(rot, 0.2);
  EXPECT_LT(trans, 0.03);
  EXPECT_LT(r.reprojection_error_px, 2.0);
  EXPECT_LT(r.score_after, r.score_before);
  EXPECT_GE(r.edge_points, 200);
  EXPECT_GT(r.depth_edge_points, 0);
  EXPECT_GT(r.intensity_edge_points, 0);
  EXPECT_GT(r.condition, 0);
  EXPECT_GT(r.time_ms, 0);
}

TEST(Alignment, StartAtTheTruthStaysThere) {
  const SyntheticAlignScene& s = Street();
  const AlignResult r =
      AlignImage(s.scene, s.camera, s.world_from_camera, s.view(), AlignOptions());
  EXPECT_EQ(r.status, "refined") << r.reason;
  EXPECT_LT(RotationDistanceDeg(r.world_from_camera.rotation, s.world_from_camera.rotation), 0.1);
  EXPECT_LT((r.world_from_camera.translation - s.world_from_camera.translation).norm(), 0.02);
}

TEST(Alignment, FeaturelessWallIsRejected) {
  SyntheticAlignOptions o;
  o.featureless = true;
  o.points = 40000;
  const SyntheticAlignScene s = MakeSyntheticAlignScene(o);
  const Rigid3d start = PerturbCameraPose(s.world_from_camera, Eigen::Vector3d(0.02, 0.01, 0),
                                          Eigen::Vector3d::Zero());
  const AlignResult r = AlignImage(s.scene, s.camera, start, s.view(), AlignOptions());
  EXPECT_EQ(r.status, "coarse");
  EXPECT_FALSE(r.reason.empty());
  EXPECT_GE(r.reprojection_error_px, 10.0);
  EXPECT_LT(RotationDistanceDeg(r.world_from_camera.rotation, start.rotation), 1e-9);
  EXPECT_EQ(r.world_from_camera.translation, start.translation);
}

TEST(Alignment, RejectsInvalidOptions) {
  const SyntheticAlignScene& s = Street();
  AlignOptions o;
  o.gate_fine_px = 50;  // gates must shrink
  EXPECT_THROW(AlignImage(s.scene, s.camera, s.world_from_camera, s.view(), o), Error);
}

}  // namespace
}  // namespace limner
