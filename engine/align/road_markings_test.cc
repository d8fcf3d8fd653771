// The road-marking check on a rendered road: lane lines, a dashed centre
// line and a crosswalk painted on a flat ground, seen by a level camera
// 1.6 m above it (f = 1000 px, so 0.3 deg is 5 px), with a wall of bright stripes ahead that is not
// ground.
#include "engine/align/road_markings.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <utility>
#include <vector>

#include "tests/support/expect_error.h"
#include "tests/support/rendered_street.h"
#include "tests/support/street_camera.h"

namespace limner {
namespace {

constexpr double kHeight = 1.6;

using test::AddScenePoint;
using test::AsphaltIntensity;
using test::PaintedRoad;

struct Road {
  Camera camera;
  Rigid3d world_from_camera;
  Scene scene;
  std::vector<uint8_t> pixels;
  int ground_points = 0;
  ImageView view() const {
    return ImageView{pixels.data(), camera.width, camera.height,
                     static_cast<size_t>(camera.width) * 3};
  }
};

Road MakeRoad() {
  Road r;
  r.camera = CentredPinhole(640, 480, 1000);
  r.world_from_camera = Rigid3d(LevelForwardRotation(), Eigen::Vector3d(0, 0, kHeight));
  auto add = [&](const Eigen::Vector3d& p, const Eigen::Vector3f& n, float intensity) {
    AddScenePoint(&r.scene, p, n, intensity);
  };
  for (double x = 3; x <= 40; x += 0.08)
    for (double y = -5; y <= 5; y += 0.08) {
      add(Eigen::Vector3d(x, y, 0), Eigen::Vector3f::UnitZ(),
          PaintedRoad(x, y) ? 1.0f : AsphaltIntensity(x, y));
      ++r.ground_points;
    }
  // A wall at x = 30 with bright vertical stripes: not ground, never selected.
  for (double y = -5; y <= 5; y += 0.08)
    for (double z = 0.1; z <= 3; z += 0.08)
      add(Eigen::Vector3d(30, y, z), Eigen::Vector3f::UnitX(),
          std::fmod(y + 5, 1.0) < 0.3 ? 1.0f : 0.2f);
  // The image: paint where the pixel's ray meets the ground, a mid gray above.
  r.pixels.assign(static_cast<size_t>(r.camera.width) * r.camera.height * 3, 150);
  for (int v = 0; v < r.camera.height; ++v)
    for (int u = 0; u < r.camera.width; ++u) {
      const Eigen::Vector3d d =
          r.world_from_camera.rotation *
          Eigen::Vector3d((u - r.camera.cx) / r.camera.fx, (v - r.camera.cy) / r.camera.fy, 1.0);
      if (d.z() >= -1e-6) continue;
      const double t = kHeight / -d.z();
      const Eigen::Vector3d hit = r.world_from_camera.translation + t * d;
      if (hit.x() > 29.9) continue;  // the wall (left mid gray)
      const uint8_t g = PaintedRoad(hit.x(), hit.y()) ? 210 : 70;
      uint8_t* px = &r.pixels[(static_cast<size_t>(v) * r.camera.width + u) * 3];
      px[0] = px[1] = px[2] = g;
    }
  return r;
}

MarkingOptions TestOptions() {
  MarkingOptions o;
  o.tophat_px = 31;  // wider than the widest stripe: the near lane lines, ~22 px
  o.blur_px = 2;
  return o;
}

Rigid3d Rotated(const Rigid3d& pose, double pitch_deg, double yaw_deg) {
  const double k = M_PI / 180;
  const Eigen::Quaterniond d(Eigen::AngleAxisd(pitch_deg * k, Eigen::Vector3d::UnitX()) *
                             Eigen::AngleAxisd(yaw_deg * k, Eigen::Vector3d::UnitY()));
  return Rigid3d(pose.rotation * d, pose.translation);
}

// The road with its image side built and its ground points chosen at the
// true pose.
struct Prepared {
  Road r = MakeRoad();
  MarkingOptions o = TestOptions();
  MarkingImage image;
  MarkingPoints p;
  Prepared() {
    image.Build(r.view(), o);
    p = SelectMarkingPoints(r.scene, r.world_from_camera, o);
  }
};

TEST(RoadMarkings, SelectsTheGroundOnly) {
  Road r = MakeRoad();
  // Ground-facing but not ground: a point with a downward normal (the sign
  // is free) stays, a roof level with the camera, a point whose normal is
  // unknown (zero) and the wall's points go.
  auto add = [&](const Eigen::Vector3d& p, const Eigen::Vector3f& n) {
    AddScenePoint(&r.scene, p, n, 1.0f);
  };
  add(Eigen::Vector3d(8, 0.5, 0), -Eigen::Vector3f::UnitZ());
  add(Eigen::Vector3d(8, 0.5, kHeight - 0.5), Eigen::Vector3f::UnitZ());
  add(Eigen::Vector3d(8, 0.6, 0), Eigen::Vector3f::Zero());
  const MarkingPoints p = SelectMarkingPoints(r.scene, r.world_from_camera, TestOptions());
  EXPECT_EQ(static_cast<int>(p.size()), r.ground_points + 1);
  for (const Eigen::Vector3d& w : p.world) ASSERT_NEAR(w.z(), 0.0, 1e-6);
  for (const Eigen::Vector3d& w : p.world)
    ASSERT_FALSE(w.x() == 8 && std::fabs(w.y() - 0.6) < 1e-6);
}

TEST(RoadMarkings, ScoresTheTruePoseAboveNearbyOnes) {
  Prepared f;
  auto& [r, o, image, p] = f;
  const MarkingScore truth = ScoreMarkings(p, r.camera, r.world_from_camera, image, o);
  ASSERT_TRUE(truth.valid);
  EXPECT_GT(truth.ncc, 0.7);  // measured 0.78 (the asphalt texture is in the intensity only)
  for (const auto& [pitch, yaw] : {std::pair{0.3, 0.0}, {-0.3, 0.0}, {0.0, 0.3}, {0.0, -0.3}}) {
    const MarkingScore off =
        ScoreMarkings(p, r.camera, Rotated(r.world_from_camera, pitch, yaw), image, o);
    ASSERT_TRUE(off.valid);
    EXPECT_LT(off.ncc, truth.ncc - 0.05) << "pitch " << pitch << " yaw " << yaw;
  }
}

TEST(RoadMarkings, SearchReturnsToTheTrueRotation) {
  Prepared f;
  auto& [r, o, image, p] = f;
  const Rigid3d start = Rotated(r.world_from_camera, 0.3, -0.25);
  const MarkingOptimum best = OptimizeMarkingRotation(p, r.camera, start, image, o);
  ASSERT_TRUE(best.score.valid);
  const double err =
      RotationDistanceDeg(best.world_from_camera.rotation, r.world_from_camera.rotation);
  std::printf("marking search from 0.39 deg off: %.4f deg off, ncc %.3f\n", err, best.score.ncc);
  EXPECT_LT(err, 0.03);  // measured 0.0125
  EXPECT_EQ(best.world_from_camera.translation, start.translation);
  // With roll searched too, from a start also rolled 0.3 deg.
  MarkingOptions with_roll = o;
  with_roll.search_roll = true;
  const Rigid3d rolled(start.rotation * Eigen::Quaterniond(Eigen::AngleAxisd(
                                            0.3 * M_PI / 180, Eigen::Vector3d::UnitZ())),
                       start.translation);
  const MarkingOptimum best3 = OptimizeMarkingRotation(p, r.camera, rolled, image, with_roll);
  const double err3 =
      RotationDistanceDeg(best3.world_from_camera.rotation, r.world_from_camera.rotation);
  std::printf("with roll, from 0.49 deg off: %.4f deg off\n", err3);
  EXPECT_LT(err3, 0.05);
  // A search bounded below the start's offset stops at the bound.
  MarkingOptions narrow = o;
  narrow.search_deg = 0.1;
  narrow.search_min_step_deg = 0.01;
  const MarkingOptimum bounded = OptimizeMarkingRotation(p, r.camera, start, image, narrow);
  EXPECT_LE(RotationDistanceDeg(bounded.world_from_camera.rotation, start.rotation),
            0.1 * std::sqrt(2.0) + 1e-9);
}

TEST(RoadMarkings, TooFewGroundPointsGiveNoScore) {
  Prepared f;
  auto& [r, o, image, p] = f;
  p.world.resize(o.min_points - 1);
  p.intensity.resize(o.min_points - 1);
  EXPECT_FALSE(ScoreMarkings(p, r.camera, r.world_from_camera, image, o).valid);
  // A map without intensity has nothing to correlate.
  r.scene.intensity.clear();
  EXPECT_EQ(SelectMarkingPoints(r.scene, r.world_from_camera, o).size(), 0u);
}

TEST(RoadMarkings, RejectsBadOptions) {
  MarkingOptions o;
  o.tophat_px = 30;
  testing::ExpectErrorContains([&] { o.Validate(); }, {"tophat_px", "30"});
  o = MarkingOptions();
  o.search_min_step_deg = 0.2;  // above search_deg / 4: the search would not start
  testing::ExpectErrorContains([&] { o.Validate(); }, {"search_min_step_deg", "0.2"});
  o = MarkingOptions();
  o.below_m = -1;
  testing::ExpectErrorContains([&] { o.Validate(); }, {"below_m", "-1"});
}

}  // namespace
}  // namespace limner
