// ColorizeImage's SSE2 bilinear sampling must give exactly the colors of the
// scalar 8.8 fixed-point formula, including on the last row and column
// (where its 8-byte loads are arranged not to run past the image).
#include "engine/color/image_colorizer.h"

#include <gtest/gtest.h>

#include <random>

namespace limner {
namespace {

// The scalar reference: rgb out in R, G, B order from a BGR image.
void ReferenceSample(const ImageView& image, float u, float v, uint8_t rgb[3]) {
  int x0 = static_cast<int>(u), y0 = static_cast<int>(v);
  if (x0 >= image.width - 1) x0 = image.width - 2;
  if (y0 >= image.height - 1) y0 = image.height - 2;
  const int ax = static_cast<int>((u - x0) * 256.0f + 0.5f);
  const int ay = static_cast<int>((v - y0) * 256.0f + 0.5f);
  const uint8_t* a = image.data + y0 * image.step + x0 * 3;
  const uint8_t* b = a + image.step;
  for (int ch = 0; ch < 3; ++ch) {
    const int top = a[ch] * (256 - ax) + a[ch + 3] * ax;
    const int bottom = b[ch] * (256 - ax) + b[ch + 3] * ax;
    rgb[2 - ch] = static_cast<uint8_t>((top * (256 - ay) + bottom * ay + 32768) >> 16);
  }
}

TEST(ColorizerSampling, MatchesScalarFixedPointEverywhere) {
  Camera camera;
  camera.name = "small";
  camera.width = 37, camera.height = 23;  // odd: rows are not padded
  camera.fx = camera.fy = 30, camera.cx = 18, camera.cy = 11;
  camera.dist = {0, 0, 0, 0, 0, 0, 0, 0};
  camera.Finalize();
  std::mt19937 rng(5);
  // Exactly width * 3 * height bytes, so a read past the last pixel would
  // leave the allocation (and show under ASan).
  std::vector<uint8_t> pixels(camera.width * camera.height * 3);
  for (uint8_t& p : pixels) p = static_cast<uint8_t>(rng());
  const ImageView view{pixels.data(), camera.width, camera.height,
                       static_cast<size_t>(camera.width) * 3};
  // Points on a fronto-parallel plane, all visible: a grid that includes the
  // last row and column exactly, plus random positions.
  Scene scene;
  const float z = 10;
  auto add = [&](float u, float v) {
    scene.point_ids.push_back(static_cast<uint32_t>(scene.size()));
    scene.positions.emplace_back((u - 18) * z / 30, (v - 11) * z / 30, z);
    scene.normals.emplace_back(0, 0, -1);
    scene.spacing.push_back(0.01f);
  };
  for (float v = 0; v <= 22; v += 0.5f)
    for (float u = 0; u <= 36; u += 0.5f) add(u, v);
  std::uniform_real_distribution<float> U(0, 36), V(0, 22);
  for (int i = 0; i < 2000; ++i) add(U(rng), V(rng));
  CandidateList out;
  ImageColorizeStats stats;
  ColorizeImage(scene, camera, Rigid3d(), view, 3, 0.5f, ImageColorizerOptions{}, &out, &stats);
  ASSERT_GT(out.size(), scene.size() * 9 / 10);
  EXPECT_EQ(stats.occluded, 0u);
  int last_row = 0, last_col = 0;
  for (const Candidate& c : out) {
    uint8_t expected[3];
    ReferenceSample(view, c.u, c.v, expected);
    ASSERT_EQ(c.rgb[0], expected[0]) << c.u << "," << c.v;
    ASSERT_EQ(c.rgb[1], expected[1]) << c.u << "," << c.v;
    ASSERT_EQ(c.rgb[2], expected[2]) << c.u << "," << c.v;
    EXPECT_EQ(c.image, 3);
    EXPECT_EQ(c.score, 0.0f);
    last_row += c.v > 21.9f;
    last_col += c.u > 35.9f;
  }
  EXPECT_GT(last_row, 10);
  EXPECT_GT(last_col, 10);
}

}  // namespace
}  // namespace limner
