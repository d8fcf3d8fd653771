#include <gtest/gtest.h>

#include <set>

#include "engine/color/image_colorizer.h"

namespace limner {
namespace {

// A camera at the origin looking down world +z (optical = world frame).
Camera TestCamera() {
  Camera c;
  c.name = "test";
  c.width = 320, c.height = 240;
  c.fx = c.fy = 300, c.cx = 160, c.cy = 120;
  c.dist = {-0.1, 0.01, 0, 0, 0, 0, 0, 0};
  c.Finalize();
  return c;
}

// A sparse grid of points on the plane z = depth, spacing s, facing the camera.
void AddPlane(Scene* scene, float depth, float half, float s, uint32_t first_id) {
  uint32_t id = first_id;
  for (float x = -half; x <= half; x += s) {
    for (float y = -half; y <= half; y += s) {
      scene->point_ids.push_back(id++);
      scene->positions.emplace_back(x, y, depth);
      scene->normals.emplace_back(0, 0, -1);
      scene->spacing.push_back(s);
    }
  }
}

struct ColorRun {
  CandidateList out;
  ImageColorizeStats stats;
};

ColorRun Colorize(const Scene& scene, const ImageColorizerOptions& options = {}) {
  static std::vector<uint8_t> pixels(320 * 240 * 3, 128);
  const ImageView view{pixels.data(), 320, 240, 320 * 3};
  ColorRun r;
  ColorizeImage(scene, TestCamera(), Rigid3d(), view, 0, 1.0f, options, &r.out, &r.stats);
  return r;
}

TEST(Visibility, SparsePointsBehindAWallAreHidden) {
  Scene scene;
  AddPlane(&scene, 10.0f, 20.0f, 0.25f, 0);  // background, sparse
  const uint32_t wall_first = static_cast<uint32_t>(scene.size());
  AddPlane(&scene, 4.0f, 0.8f, 0.1f, 1000000);  // a small wall in front, also sparse
  const ColorRun r = Colorize(scene);
  // Background points whose ray passes through the wall's extent are hidden.
  std::set<uint32_t> colored;
  for (const Candidate& c : r.out) colored.insert(c.point);
  int hidden_ok = 0, behind = 0;
  for (uint32_t i = 0; i < wall_first; ++i) {
    const Eigen::Vector3f& p = scene.positions[i];
    // Well inside the wall's shadow (x/z, y/z within 0.7/4) vs well outside.
    if (std::abs(p.x()) / 10 < 0.15f && std::abs(p.y()) / 10 < 0.15f) {
      ++behind;
      hidden_ok += !colored.count(scene.point_ids[i]);
    }
  }
  ASSERT_GT(behind, 50);
  EXPECT_EQ(hidden_ok, behind);
  EXPECT_GT(r.stats.occluded, 0u);
  // All wall points are visible.
  for (uint32_t i = wall_first; i < scene.size(); ++i)
    EXPECT_TRUE(colored.count(scene.point_ids[i])) << "wall point " << i;
  // Background far from the wall's silhouette is visible.
  int visible_far = 0, far = 0;
  for (uint32_t i = 0; i < wall_first; ++i) {
    const Eigen::Vector3f& p = scene.positions[i];
    if (std::abs(p.x()) / 10 > 0.3f && std::abs(p.x()) / 10 < 0.4f && std::abs(p.y()) < 2) {
      ++far;
      visible_far += colored.count(scene.point_ids[i]) > 0;
    }
  }
  ASSERT_GT(far, 20);
  EXPECT_EQ(visible_far, far);
}

TEST(Visibility, WithoutSplatsSparseBackgroundLeaksThrough) {
  // The reason splats exist: with zero splat size, gaps between the wall's
  // points let background points through. (Spacings chosen so the two grids
  // do not line up in angle.)
  Scene scene;
  AddPlane(&scene, 10.0f, 20.0f, 0.25f, 0);
  AddPlane(&scene, 4.0f, 0.8f, 0.13f, 1000000);
  ImageColorizerOptions no_splat;
  no_splat.visibility.splat_scale = 0;
  EXPECT_LT(Colorize(scene, no_splat).stats.occluded, Colorize(scene).stats.occluded);
}

TEST(Visibility, FlagsDepthEdgesAndBorders) {
  Scene scene;
  AddPlane(&scene, 10.0f, 20.0f, 0.1f, 0);
  AddPlane(&scene, 4.0f, 0.8f, 0.05f, 1000000);
  const ColorRun r = Colorize(scene);
  EXPECT_GT(r.stats.at_edge, 0u);
  EXPECT_GT(r.stats.near_border, 0u);
  for (const Candidate& c : r.out) {
    const bool near_border = c.u < 16 || c.v < 16 || c.u > 320 - 17 || c.v > 240 - 17;
    EXPECT_EQ(near_border, (c.flags & kCandidateNearBorder) != 0);
    // Points far from the wall's silhouette (at u,v ~ 160 +- 60) are not edges.
    const float du = std::abs(c.u - 160), dv = std::abs(c.v - 120);
    if (du < 40 && dv < 40) {
      EXPECT_FALSE(c.flags & kCandidateAtDepthEdge) << c.u << "," << c.v;
    }
  }
  // The wall's rim is an edge: wall points near u = 160 +- 60 are flagged.
  int rim = 0, rim_flagged = 0;
  for (const Candidate& c : r.out) {
    if (c.point < 1000000) continue;
    if (std::abs(std::abs(c.u - 160) - 60) < 2 && std::abs(c.v - 120) < 30) {
      ++rim;
      rim_flagged += (c.flags & kCandidateAtDepthEdge) != 0;
    }
  }
  ASSERT_GT(rim, 5);
  EXPECT_GT(rim_flagged, rim * 8 / 10);
}

TEST(Visibility, SlantedGroundIsNotSelfOccluded) {
  // A ground plane seen at grazing angles: flat splats must not hide it.
  Scene scene;
  uint32_t id = 0;
  for (float x = -5; x <= 5; x += 0.15f) {
    for (float z = 2; z <= 30; z += 0.15f) {
      scene.point_ids.push_back(id++);
      scene.positions.emplace_back(x, 1.5f, z);  // y down: ground 1.5 m below the camera
      scene.normals.emplace_back(0, -1, 0);
      scene.spacing.push_back(0.15f);
    }
  }
  const ColorRun r = Colorize(scene);
  EXPECT_GT(r.stats.projected, 1000u);
  EXPECT_LT(r.stats.occluded, r.stats.projected / 50);
}

TEST(Visibility, SamplesBilinearly) {
  std::vector<uint8_t> px(4 * 4 * 3, 0);
  for (int y = 0; y < 4; ++y)
    for (int x = 0; x < 4; ++x)
      px[(y * 4 + x) * 3 + 2] = static_cast<uint8_t>(x * 10);  // red = 10x
  const ImageView view{px.data(), 4, 4, 12};
  float rgb[3];
  view.SampleRgb(1.25f, 2.0f, rgb);
  EXPECT_NEAR(rgb[0], 12.5f, 1e-4);
  EXPECT_NEAR(rgb[2], 0.0f, 1e-4);
  view.SampleRgb(3.0f, 3.0f, rgb);  // the last pixel is reachable
  EXPECT_NEAR(rgb[0], 30.0f, 1e-4);
}

}  // namespace
}  // namespace limner
