#include "engine/align/project_block.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cstring>
#include <random>
#include <vector>

#include "engine/core/camera.h"

namespace limner {
namespace {

// The blocked projector must reproduce Camera::Project<float> bit for bit on
// the points it keeps (the alignment's edges and NID samples depend on it),
// and keep exactly the points the scalar test keeps.
void ExpectSameAsScalar(Camera camera) {
  camera.Finalize();
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> xy(-12.0f, 12.0f), z(-2.0f, 30.0f);
  std::vector<Eigen::Vector3f> pts(1000);
  for (auto& p : pts) p = Eigen::Vector3f(xy(rng), xy(rng), z(rng));
  const Eigen::Matrix3f R =
      Eigen::AngleAxisf(0.3f, Eigen::Vector3f(0.2f, -1.0f, 0.4f).normalized()).toRotationMatrix();
  const Eigen::Vector3f t(0.3f, -0.2f, 1.5f);
  const float lo = 4.0f, hi_u = camera.width - 1 - 4.0f, hi_v = camera.height - 1 - 4.0f;
  const align_internal::BlockProjector projector(camera, R, t, lo, lo, hi_u, hi_v);
  align_internal::ProjectedPoints block;
  int kept = 0;
  for (size_t base = 0; base < pts.size(); base += align_internal::kProjectBlock) {
    const size_t n = std::min(align_internal::kProjectBlock, pts.size() - base);
    projector.Project(pts, base, n, &block);
    for (size_t j = 0; j < n; ++j) {
      const Eigen::Vector3f pc = R * pts[base + j] + t;
      float uv[2];
      const bool ok = camera.Project(pc.data(), uv) && uv[0] >= lo && uv[1] >= lo &&
                      uv[0] <= hi_u && uv[1] <= hi_v;
      ASSERT_EQ(ok, block.keep[j] != 0) << "point " << base + j;
      if (!ok) continue;
      ++kept;
      EXPECT_EQ(0, std::memcmp(&uv[0], &block.u[j], 4)) << uv[0] << " vs " << block.u[j];
      EXPECT_EQ(0, std::memcmp(&uv[1], &block.v[j], 4)) << uv[1] << " vs " << block.v[j];
      EXPECT_EQ(0, std::memcmp(&pc[2], &block.z[j], 4));
    }
  }
  EXPECT_GT(kept, 50);
}

Camera BaseCamera() {
  Camera c;
  c.name = "test";
  c.width = 1280, c.height = 1024;
  c.fx = 1000, c.fy = 1010, c.cx = 641.3, c.cy = 509.7;
  return c;
}

TEST(AlignProjectBlock, PlumbBobMatchesScalarProject) {
  Camera c = BaseCamera();
  c.model = DistortionModel::kPlumbBob;
  c.dist = {-0.28, 0.09, 0.0012, -0.0007, -0.01, 0, 0, 0};
  ExpectSameAsScalar(c);
}

TEST(AlignProjectBlock, RationalMatchesScalarProject) {
  Camera c = BaseCamera();
  c.model = DistortionModel::kRationalPolynomial;
  c.dist = {-0.2, 0.05, 0.001, 0.0005, 0.002, 0.1, -0.02, 0.003};
  ExpectSameAsScalar(c);
}

TEST(AlignProjectBlock, EquidistantMatchesScalarProject) {
  Camera c = BaseCamera();
  c.model = DistortionModel::kEquidistant;
  c.dist = {0.05, -0.01, 0.002, -0.0003, 0, 0, 0, 0};
  ExpectSameAsScalar(c);
}

TEST(AlignProjectBlock, NoDistortionMatchesScalarProject) { ExpectSameAsScalar(BaseCamera()); }

}  // namespace
}  // namespace limner
