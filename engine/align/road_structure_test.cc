// The road-structure fallback on the rendered street: from a start a few
// degrees off in all three axes it finds the camera's rotation; without
// paint, or without anything vertical in the image, it refuses.
#include "engine/align/road_structure.h"

#include <gtest/gtest.h>

#include "engine/align/alignment.h"
#include "tests/support/expect_error.h"
#include "tests/support/rendered_street.h"

namespace limner {
namespace {

RoadStructureOptions TestOptions() {
  RoadStructureOptions o;
  o.markings.tophat_px = 31;  // wider than the widest stripe here (the near lane lines)
  o.markings.blur_px = 2;
  o.markings.min_points = 500;
  return o;
}

Rigid3d Start(const Rigid3d& truth, double roll, double pitch, double yaw) {
  const double k = M_PI / 180;
  return PerturbCameraPose(truth, Eigen::Vector3d(pitch, yaw, roll) * k, Eigen::Vector3d::Zero());
}

TEST(RoadStructure, FindsTheRotationFromAFewDegreesOff) {
  const test::RenderedStreet s = test::MakeRenderedStreet();
  for (const Eigen::Vector3d& rpy :
       {Eigen::Vector3d(2, 2, 2), Eigen::Vector3d(-3, 1, -2.5), Eigen::Vector3d(1, -3, 3)}) {
    const Rigid3d start = Start(s.world_from_camera, rpy.x(), rpy.y(), rpy.z());
    const RoadStructureResult r =
        AlignRoadStructure(s.scene, s.camera, start, s.view(), TestOptions());
    const double err =
        RotationDistanceDeg(r.world_from_camera.rotation, s.world_from_camera.rotation);
    EXPECT_TRUE(r.accepted) << r.reason;
    if (!(err < 0.1)) {
      const Eigen::AngleAxisd e(s.world_from_camera.rotation.inverse() *
                                r.world_from_camera.rotation);
      const RoadStructureResult at_truth =
          AlignRoadStructure(s.scene, s.camera, s.world_from_camera, s.view(), TestOptions());
      ADD_FAILURE() << "from " << rpy.transpose() << ": " << err << " deg off, rot_cam "
                    << (e.axis() * e.angle() * 180 / M_PI).transpose() << ", score " << r.score
                    << " (at the truth " << at_truth.score_start << "), paint " << r.paint_ncc
                    << ", poles " << r.pole_z << ", roll image " << r.roll_image_deg << " pose "
                    << r.roll_pose_deg;
    }
    // Translation is held.
    EXPECT_EQ(r.world_from_camera.translation, start.translation);
    EXPECT_GT(r.score - r.runner_up, TestOptions().min_margin);
    EXPECT_GT(r.pole_points, 0);
  }
}

// A camera carried upside down (rolled 180 deg): its up finds no ground
// below it, the opposite one does, and the image lines (which have no sign)
// still give the roll.
TEST(RoadStructure, FindsAnUpsideDownCamera) {
  test::StreetOptions so;
  so.roll_deg = 180.8;
  const test::RenderedStreet s = test::MakeRenderedStreet(so);
  const Rigid3d start = Start(s.world_from_camera, 2, 2, 2);
  const RoadStructureResult r =
      AlignRoadStructure(s.scene, s.camera, start, s.view(), TestOptions());
  EXPECT_TRUE(r.accepted) << r.reason;
  EXPECT_LT(RotationDistanceDeg(r.world_from_camera.rotation, s.world_from_camera.rotation), 0.1);
}

TEST(RoadStructure, RefusesWithoutPaint) {
  test::StreetOptions so;
  so.paint = false;
  const test::RenderedStreet s = test::MakeRenderedStreet(so);
  const Rigid3d start = Start(s.world_from_camera, 2, 2, 2);
  const RoadStructureResult r =
      AlignRoadStructure(s.scene, s.camera, start, s.view(), TestOptions());
  EXPECT_FALSE(r.accepted);
  EXPECT_NE(r.reason.find("paint"), std::string::npos) << r.reason;
  EXPECT_EQ(r.world_from_camera.translation, start.translation);
  EXPECT_LT(RotationDistanceDeg(r.world_from_camera.rotation, start.rotation), 1e-12);
}

TEST(RoadStructure, RefusesWithoutAnythingVerticalInTheImage) {
  test::StreetOptions so;
  so.poles = false;
  const test::RenderedStreet s = test::MakeRenderedStreet(so);
  const RoadStructureResult r = AlignRoadStructure(
      s.scene, s.camera, Start(s.world_from_camera, 2, 2, 2), s.view(), TestOptions());
  EXPECT_FALSE(r.accepted);
  EXPECT_NE(r.reason.find("vertical"), std::string::npos) << r.reason;
}

// Through AlignImage: the street's edges are left out of reach (the search
// region is shrunk to nothing, so the edge stages are rejected), and the
// fallback places the camera, marked as such, with a reprojection error of at
// least road_min_error_px; switched off, the start is kept.
TEST(RoadStructure, AlignImageFallsBackToTheRoad) {
  const test::RenderedStreet s = test::MakeRenderedStreet();
  const Rigid3d start = Start(s.world_from_camera, 2, -2, 2);
  AlignOptions o;
  o.min_edge_points = 1000000;  // the edge stages (and their sparse tier) refuse at once
  o.sparse_min_edge_points = 1000000;
  o.edge_only_min_edge_points = 1000000;
  o.road = TestOptions();
  const AlignResult r = AlignImage(s.scene, s.camera, start, s.view(), o);
  EXPECT_TRUE(r.refined) << r.reason;
  EXPECT_EQ(r.method, AlignMethod::kRoad);
  EXPECT_TRUE(r.road_tried);
  EXPECT_LT(RotationDistanceDeg(r.world_from_camera.rotation, s.world_from_camera.rotation), 0.1);
  EXPECT_GE(r.reprojection_error_px, o.road_min_error_px);
  o.road_fallback = false;
  const AlignResult off = AlignImage(s.scene, s.camera, start, s.view(), o);
  EXPECT_FALSE(off.refined);
  EXPECT_FALSE(off.road_tried);
  EXPECT_NE(off.reason.find("too few edges"), std::string::npos) << off.reason;
}

// The LiDAR's paint shifted 0.35 m sideways (as a map whose intensity lags
// its positions would be): the road score moves the camera off the truth,
// and the edges at the start (the truth: poles and horizon) say it got
// worse, so AlignImage refuses the road pose.
TEST(RoadStructure, AlignImageRefusesARoadPoseTheEdgesContradict) {
  test::RenderedStreet s = test::MakeRenderedStreet();
  for (size_t i = 0; i < s.scene.size(); ++i) {
    const Eigen::Vector3f& p = s.scene.positions[i];
    if (std::fabs(p.z()) > 1e-4) continue;  // ground only
    s.scene.intensity[i] =
        test::PaintedRoad(p.x(), p.y() - 0.35) ? 1.0f : test::AsphaltIntensity(p.x(), p.y());
  }
  AlignOptions o;
  o.min_edge_points = 1000000;  // the edge stages (and their sparse tier) refuse at once
  o.sparse_min_edge_points = 1000000;
  o.edge_only_min_edge_points = 1000000;
  o.road = TestOptions();
  const AlignResult r = AlignImage(s.scene, s.camera, s.world_from_camera, s.view(), o);
  ASSERT_TRUE(r.road_tried);
  EXPECT_FALSE(r.refined) << "road pose "
                          << RotationDistanceDeg(r.world_from_camera.rotation,
                                                 s.world_from_camera.rotation)
                          << " deg off";
  EXPECT_FALSE(r.road.accepted);
  EXPECT_NE(r.reason.find("contradicts the image: its edge score is worse"), std::string::npos)
      << r.reason;
  EXPECT_LT(RotationDistanceDeg(r.world_from_camera.rotation, s.world_from_camera.rotation), 1e-9);
}

TEST(RoadStructure, RejectsBadOptions) {
  RoadStructureOptions o;
  o.grid_step_deg = 8;
  testing::ExpectErrorContains([&] { o.Validate(); }, {"grid_step_deg", "8"});
  o = RoadStructureOptions();
  o.min_step_deg = 2;
  testing::ExpectErrorContains([&] { o.Validate(); }, {"min_step_deg", "2"});
  o = RoadStructureOptions();
  o.max_ground_points = 10;
  testing::ExpectErrorContains([&] { o.Validate(); }, {"max_ground_points", "10"});
  o = RoadStructureOptions();
  o.grid_step_deg = 0.1;  // 121^3 rotations
  testing::ExpectErrorContains([&] { o.Validate(); }, {"too large", "0.1"});
  o = RoadStructureOptions();
  o.min_paint_ncc = 2;
  testing::ExpectErrorContains([&] { o.Validate(); }, {"min_paint_ncc", "2"});
  o = RoadStructureOptions();
  o.vertical.stripe_px = 4;
  testing::ExpectErrorContains([&] { o.Validate(); }, {"stripe_px", "4"});
}

}  // namespace
}  // namespace limner
