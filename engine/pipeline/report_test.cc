// A job result's JSON (the spill files the daemon and `colorize --data`
// resume from) keeps the alignment's method and the road fallback's figures,
// and reads results written before they existed.
#include "engine/pipeline/report.h"

#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

namespace limner {
namespace {

ImageResult RoadResult() {
  ImageResult r;
  r.name = "frame.jpg";
  r.camera = "cam";
  r.status = ImageStatus::kRefined;
  r.refine_attempted = true;
  r.world_from_camera =
      Rigid3d(Eigen::Quaterniond(Eigen::AngleAxisd(0.1, Eigen::Vector3d::UnitY())),
              Eigen::Vector3d(1, 2, 3));
  r.alignment.refined = true;
  r.alignment.method = AlignMethod::kRoad;
  r.alignment.world_from_camera = r.world_from_camera;
  r.alignment.road_tried = true;
  RoadStructureResult& q = r.alignment.road;
  q.accepted = true;
  q.score_start = -0.13;
  q.score = 0.37;
  q.runner_up = 0.16;
  q.paint_ncc = 0.35;
  q.pole_z = 0.6;
  q.roll_image_deg = 0.28;
  q.roll_pose_deg = -0.19;
  q.ground_points = 7373;
  q.pole_points = 253;
  q.vertical_segments = 6;
  q.evaluations = 2481;
  q.time_ms = 962.5;
  return r;
}

TEST(ReportJson, KeepsTheRoadFallbacksFigures) {
  const ImageResult r = RoadResult();
  const ImageResult back = ImageResultFromJson(ImageResultToJson(r), "test");
  EXPECT_EQ(back.alignment.method, AlignMethod::kRoad);
  ASSERT_TRUE(back.alignment.road_tried);
  const RoadStructureResult& q = back.alignment.road;
  EXPECT_TRUE(q.accepted);
  EXPECT_EQ(q.score, 0.37);
  EXPECT_EQ(q.runner_up, 0.16);
  EXPECT_EQ(q.paint_ncc, 0.35);
  EXPECT_EQ(q.roll_pose_deg, -0.19);
  EXPECT_EQ(q.ground_points, 7373);
  EXPECT_EQ(q.vertical_segments, 6);
  EXPECT_EQ(q.evaluations, 2481);
  EXPECT_EQ(q.world_from_camera.translation, r.world_from_camera.translation);
}

TEST(ReportJson, ReadsResultsFromBeforeTheFallback) {
  nlohmann::json j = nlohmann::json::parse(ImageResultToJson(RoadResult()));
  j["alignment"].erase("method");
  j["alignment"].erase("road");
  const ImageResult back = ImageResultFromJson(j.dump(), "old");
  EXPECT_EQ(back.alignment.method, AlignMethod::kEdges);  // refined then meant the edge stages
  EXPECT_FALSE(back.alignment.road_tried);
  j["alignment"]["status"] = "coarse";
  EXPECT_EQ(ImageResultFromJson(j.dump(), "old").alignment.method, AlignMethod::kNone);
}

}  // namespace
}  // namespace limner
