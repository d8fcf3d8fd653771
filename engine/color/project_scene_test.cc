// ProjectScene's float fast path must agree with the reference
// Camera::Project (double) for every distortion model.
#include <gtest/gtest.h>

#include <random>

#include "engine/color/image_colorizer.h"

namespace limner {
namespace {

Camera MakeCamera(DistortionModel model, std::array<double, 8> dist) {
  Camera c;
  c.name = "test";
  c.width = 1280, c.height = 1024;
  c.fx = 910, c.fy = 905, c.cx = 641.5, c.cy = 509.25;
  c.model = model;
  c.dist = dist;
  c.Finalize();
  return c;
}

void ExpectMatchesReference(const Camera& camera) {
  Scene scene;
  scene.origin = Eigen::Vector3d(5e5, 4e6, 30);  // UTM-sized: positions are relative
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> U(-1, 1);
  for (int i = 0; i < 20000; ++i) {
    scene.point_ids.push_back(i);
    scene.positions.push_back(Eigen::Vector3f(8 * U(rng), 8 * U(rng), 10 + 6 * U(rng)));
    scene.normals.push_back(Eigen::Vector3f(U(rng), U(rng), U(rng)).normalized());
    scene.spacing.push_back(0.02f);
  }
  const Rigid3d world_from_camera(
      Eigen::Quaterniond(Eigen::AngleAxisd(0.1, Eigen::Vector3d(0.3, 1, 0.2).normalized())),
      scene.origin + Eigen::Vector3d(0.5, -0.3, 0.2));
  ProjectedPoints pts;
  ProjectScene(scene, camera, world_from_camera, VisibilityOptions{}, &pts);
  const Rigid3d camera_from_world = world_from_camera.Inverse();
  size_t expected = 0;
  for (size_t i = 0; i < scene.size(); ++i) {
    const Eigen::Vector3d pw = scene.origin + scene.positions[i].cast<double>();
    Eigen::Vector2d uv;
    if (camera.Project(camera_from_world * pw, &uv) && camera.InImage(uv)) ++expected;
  }
  ASSERT_GT(expected, 5000u);
  EXPECT_NEAR(static_cast<double>(pts.size()), static_cast<double>(expected), 2.0);
  for (size_t k = 0; k < pts.size(); ++k) {
    const size_t i = pts.scene_index[k];
    const Eigen::Vector3d pw = scene.origin + scene.positions[i].cast<double>();
    const Eigen::Vector3d pc = camera_from_world * pw;
    Eigen::Vector2d uv;
    ASSERT_TRUE(camera.Project(pc, &uv));
    ASSERT_NEAR(pts.u[k], uv.x(), 2e-3) << "point " << i;
    ASSERT_NEAR(pts.v[k], uv.y(), 2e-3) << "point " << i;
    ASSERT_NEAR(pts.range[k], pc.norm(), 1e-4);
    const Eigen::Vector3d n = scene.normals[i].cast<double>();
    const double cos_inc = std::abs(n.dot(pw - world_from_camera.translation)) / pc.norm();
    ASSERT_NEAR(pts.cos_incidence[k], cos_inc, 1e-4);
  }
}

TEST(ProjectScene, PlumbBobMatchesCameraProject) {
  ExpectMatchesReference(
      MakeCamera(DistortionModel::kPlumbBob, {-0.28, 0.08, 1e-3, -2e-3, -0.01, 0, 0, 0}));
}

TEST(ProjectScene, RationalPolynomialMatchesCameraProject) {
  ExpectMatchesReference(MakeCamera(DistortionModel::kRationalPolynomial,
                                    {0.3, -0.1, 5e-4, -1e-4, 0.01, 0.6, -0.05, 0.02}));
}

TEST(ProjectScene, EquidistantMatchesCameraProject) {
  ExpectMatchesReference(
      MakeCamera(DistortionModel::kEquidistant, {0.05, -0.01, 0.002, 0, 0, 0, 0, 0}));
}

}  // namespace
}  // namespace limner
