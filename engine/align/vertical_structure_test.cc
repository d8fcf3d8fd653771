// Vertical structure on the rendered street: the image's vertical vanishing
// direction gives the camera's roll, the LiDAR pole columns are found and
// walls are not, the stripe image scores poles where they are.
#include "engine/align/vertical_structure.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "tests/support/expect_error.h"
#include "tests/support/rendered_street.h"

namespace limner {
namespace {

TEST(VerticalStructure, ImageVerticalGivesTheCameraRoll) {
  for (double roll : {-2.0, 0.0, 1.2}) {
    test::StreetOptions so;
    so.roll_deg = roll;
    const test::RenderedStreet s = test::MakeRenderedStreet(so);
    const ImageVertical v = EstimateImageVertical(s.view(), s.camera, VerticalOptions());
    ASSERT_TRUE(v.valid) << v.segments << " segments, " << v.inliers << " inliers";
    // Both sides of each of the poles in view.
    EXPECT_GE(v.inliers, 8);
    const double truth = PoseRollDeg(s.world_from_camera, Eigen::Vector3d::UnitZ());
    EXPECT_NEAR(truth, roll, 0.05);  // the pose's roll about the world vertical
    EXPECT_NEAR(v.RollDeg(), truth, 0.05) << "roll " << roll;
  }
}

TEST(VerticalStructure, NoPolesNoVertical) {
  test::StreetOptions so;
  so.poles = false;
  const test::RenderedStreet s = test::MakeRenderedStreet(so);
  const ImageVertical v = EstimateImageVertical(s.view(), s.camera, VerticalOptions());
  EXPECT_FALSE(v.valid) << v.inliers << " inliers";
}

TEST(VerticalStructure, SelectsPolesNotGroundOrWalls) {
  test::RenderedStreet s = test::MakeRenderedStreet();
  // A wall across the road end and a hedge: vertical extent, but wide.
  for (double y = -6; y <= 6; y += 0.08)
    for (double z = 0.1; z <= 3; z += 0.08) {
      s.scene.point_ids.push_back(static_cast<uint32_t>(s.scene.size()));
      s.scene.positions.push_back(Eigen::Vector3f(44, y, z));
      s.scene.normals.push_back(Eigen::Vector3f::UnitX());
      s.scene.spacing.push_back(0.08f);
      s.scene.intensity.push_back(0.3f);
    }
  const VerticalOptions o;
  const std::vector<Eigen::Vector3d> poles = SelectPolePoints(s.scene, Eigen::Vector3d::UnitZ(), o);
  int kept_expected = 0;  // pole points from band_lo_m up to band_hi_m + keep_above_m
  for (size_t i = 0; i < s.scene.size(); ++i) {
    const Eigen::Vector3f& p = s.scene.positions[i];
    const bool on_pole = std::fabs(p.x() - 44) > 0.01 && p.z() > 0.01;
    kept_expected += on_pole && p.z() > o.band_lo_m && p.z() < o.band_hi_m + o.keep_above_m;
  }
  EXPECT_EQ(static_cast<int>(poles.size()), kept_expected);
  for (const Eigen::Vector3d& p : poles) {
    ASSERT_GT(p.z(), o.band_lo_m);
    ASSERT_LT(p.x(), 43.5) << "a wall point";
  }
}

TEST(VerticalStructure, StripesScorePolesWhereTheyAre) {
  const test::RenderedStreet s = test::MakeRenderedStreet();
  StripeImage stripes;
  stripes.Build(s.view(), VerticalOptions());
  const std::vector<Eigen::Vector3d> poles =
      SelectPolePoints(s.scene, Eigen::Vector3d::UnitZ(), VerticalOptions());
  const double at_truth = stripes.ZScore(poles, s.camera, s.world_from_camera);
  const double off =
      stripes.ZScore(poles, s.camera,
                     PerturbCameraPose(s.world_from_camera, Eigen::Vector3d(0, 1.5 * M_PI / 180, 0),
                                       Eigen::Vector3d::Zero()));
  EXPECT_GT(at_truth, 1.5);
  EXPECT_LT(off, 0.5 * at_truth);
}

TEST(VerticalStructure, GroundPlaneIgnoresKerbs) {
  std::mt19937 rng(3);
  std::normal_distribution<double> noise(0, 0.02);
  std::uniform_real_distribution<double> U(-10, 10), H(0.15, 0.6);
  const Eigen::Vector3d up =
      Eigen::AngleAxisd(2.0 * M_PI / 180, Eigen::Vector3d(1, 1, 0).normalized()) *
      Eigen::Vector3d::UnitZ();
  const Eigen::Vector3d e1 = up.unitOrthogonal(), e2 = up.cross(e1);
  std::vector<Eigen::Vector3d> ground;
  for (int i = 0; i < 5000; ++i) {
    const double h = i % 10 == 0 ? H(rng) : noise(rng);  // a tenth on kerbs and verges
    ground.push_back(U(rng) * e1 + U(rng) * e2 + (h - 1.6) * up);
  }
  const GroundPlane fit = FitGroundPlane(ground, Eigen::Vector3d::UnitZ());
  EXPECT_LT(std::acos(std::min(1.0, fit.up.dot(up))) * 180 / M_PI, 0.05);
  EXPECT_NEAR(fit.Height(Eigen::Vector3d::Zero()), 1.6, 0.01);  // the origin is 1.6 m above it
}

TEST(VerticalStructure, RejectsBadOptions) {
  VerticalOptions o;
  o.stripe_px = 40;
  testing::ExpectErrorContains([&] { o.Validate(); }, {"stripe_px", "40"});
  o = VerticalOptions();
  o.band_hi_m = 0.2;
  testing::ExpectErrorContains([&] { o.Validate(); }, {"band", "0.2"});
  o = VerticalOptions();
  o.min_inliers = 1;
  testing::ExpectErrorContains([&] { o.Validate(); }, {"min_inliers", "1"});
}

}  // namespace
}  // namespace limner
