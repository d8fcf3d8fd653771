// Camera projection against OpenCV (cv::projectPoints, cv::fisheye), the
// PixelToRay inverse, and the max_r2 guard against folding polynomials.
#include "engine/core/camera.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <opencv2/core.hpp>
#include <random>
#include <vector>

#include "engine/core/check.h"
#include "engine/io/camera_yaml.h"

// The OpenCV reference lives in calib3d, which the test binary links only
// when the build defines LIMNER_TEST_HAVE_CALIB3D (OpenCV component
// "calib3d"); without it the comparisons are skipped, loudly.
#ifdef LIMNER_TEST_HAVE_CALIB3D
#include <opencv2/calib3d.hpp>
#define LIMNER_REQUIRE_CALIB3D() \
  do {                           \
  } while (false)
#else
#define LIMNER_REQUIRE_CALIB3D() \
  GTEST_SKIP() << "OpenCV calib3d not linked: define LIMNER_TEST_HAVE_CALIB3D and link it"
#endif

namespace limner {
namespace {

void OpenCvProjectPoints(const std::vector<cv::Point3d>& points, const cv::Mat& K,
                         const std::vector<double>& d, std::vector<cv::Point2d>* uv) {
#ifdef LIMNER_TEST_HAVE_CALIB3D
  const cv::Mat zero = cv::Mat::zeros(3, 1, CV_64F);
  cv::projectPoints(points, zero, zero, K, d, *uv);
#endif
}

void OpenCvFisheyeProjectPoints(const std::vector<cv::Point3d>& points, const cv::Mat& K,
                                const std::vector<double>& d, std::vector<cv::Point2d>* uv) {
#ifdef LIMNER_TEST_HAVE_CALIB3D
  const cv::Mat zero = cv::Mat::zeros(3, 1, CV_64F);
  cv::fisheye::projectPoints(points, *uv, zero, zero, K, d);
#endif
}

Camera MakeCamera(DistortionModel model, std::vector<double> d, int width = 1280, int height = 960,
                  double fx = 900, double fy = 905, double cx = 641.5, double cy = 478.25) {
  Camera cam;
  cam.name = "test";
  cam.width = width;
  cam.height = height;
  cam.fx = fx;
  cam.fy = fy;
  cam.cx = cx;
  cam.cy = cy;
  cam.model = model;
  for (size_t i = 0; i < d.size(); ++i) cam.dist[i] = d[i];
  cam.Finalize();
  return cam;
}

cv::Mat CameraMatrix(const Camera& cam) {
  return (cv::Mat_<double>(3, 3) << cam.fx, 0, cam.cx, 0, cam.fy, cam.cy, 0, 0, 1);
}

// Random points in front of the camera whose undistorted normalized
// coordinates cover the image's field of view (and a little beyond).
std::vector<cv::Point3d> RandomPinholePoints(const Camera& cam, int n, double fov_scale,
                                             uint32_t seed) {
  std::mt19937 rng(seed);
  const double xmax = fov_scale * std::max(cam.cx, cam.width - cam.cx) / cam.fx;
  const double ymax = fov_scale * std::max(cam.cy, cam.height - cam.cy) / cam.fy;
  std::uniform_real_distribution<double> ux(-xmax, xmax), uy(-ymax, ymax), uz(0.5, 80.0);
  std::vector<cv::Point3d> points;
  while (static_cast<int>(points.size()) < n) {
    const double x = ux(rng), y = uy(rng), z = uz(rng);
    if (x * x + y * y >= cam.max_r2) continue;
    points.emplace_back(x * z, y * z, z);
  }
  return points;
}

double MaxDifferencePx(const Camera& cam, const std::vector<cv::Point3d>& points,
                       const std::vector<cv::Point2d>& reference) {
  double worst = 0;
  for (size_t i = 0; i < points.size(); ++i) {
    const Eigen::Vector3d p(points[i].x, points[i].y, points[i].z);
    Eigen::Vector2d uv;
    EXPECT_TRUE(cam.Project(p, &uv)) << "point " << i << " rejected";
    worst = std::max(worst, (uv - Eigen::Vector2d(reference[i].x, reference[i].y)).norm());
  }
  return worst;
}

double CompareWithProjectPoints(const Camera& cam, int coefficient_count) {
  const std::vector<cv::Point3d> points = RandomPinholePoints(cam, 5000, 1.0, 42);
  std::vector<double> d(cam.dist.begin(), cam.dist.begin() + coefficient_count);
  std::vector<cv::Point2d> reference;
  OpenCvProjectPoints(points, CameraMatrix(cam), d, &reference);
  if (reference.size() != points.size()) {
    ADD_FAILURE() << "OpenCV returned " << reference.size() << " points";
    return 1e9;
  }
  return MaxDifferencePx(cam, points, reference);
}

TEST(CameraTest, PlumbBobFiveCoefficientsMatchesOpenCV) {
  LIMNER_REQUIRE_CALIB3D();
  const Camera cam = MakeCamera(DistortionModel::kPlumbBob, {-0.28, 0.09, 1.2e-3, -6e-4, -0.012});
  EXPECT_LT(CompareWithProjectPoints(cam, 5), 1e-6);
}

TEST(CameraTest, PlumbBobFourCoefficientsMatchesOpenCV) {
  LIMNER_REQUIRE_CALIB3D();
  const Camera cam = MakeCamera(DistortionModel::kPlumbBob, {-0.1192, 0.162, 0.00073985, 0.0014},
                                1920, 1200, 2152.8, 2155.5, 971.3, 605.9);
  EXPECT_LT(CompareWithProjectPoints(cam, 4), 1e-6);
}

TEST(CameraTest, RationalPolynomialMatchesOpenCV) {
  LIMNER_REQUIRE_CALIB3D();
  const Camera cam = MakeCamera(DistortionModel::kRationalPolynomial,
                                {0.12, -0.02, 4e-4, -2e-4, 0.001, 0.38, -0.01, 0.004}, 1280, 960,
                                1000, 1005, 641.5, 478.25);
  EXPECT_LT(CompareWithProjectPoints(cam, 8), 1e-6);
}

TEST(CameraTest, EquidistantMatchesOpenCVFisheye) {
  LIMNER_REQUIRE_CALIB3D();
  // A 1280x1024 fisheye with 600 px/rad: the corners see ~77 degrees off axis.
  const Camera cam = MakeCamera(DistortionModel::kEquidistant, {-0.013, 0.021, -0.0061, 0.0009},
                                1280, 1024, 600, 601, 640.7, 511.2);
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> utheta(0.0, 80.0 * M_PI / 180.0), uphi(-M_PI, M_PI),
      urange(0.3, 40.0);
  std::vector<cv::Point3d> points;
  for (int i = 0; i < 5000; ++i) {
    const double theta = utheta(rng), phi = uphi(rng), range = urange(rng);
    points.emplace_back(range * std::sin(theta) * std::cos(phi),
                        range * std::sin(theta) * std::sin(phi), range * std::cos(theta));
  }
  points.emplace_back(0.0, 0.0, 3.0);  // exactly on the axis
  std::vector<cv::Point2d> reference;
  const std::vector<double> d(cam.dist.begin(), cam.dist.begin() + 4);
  OpenCvFisheyeProjectPoints(points, CameraMatrix(cam), d, &reference);
  ASSERT_EQ(reference.size(), points.size());
  EXPECT_LT(MaxDifferencePx(cam, points, reference), 1e-6);
}

// Every pixel center on a grid, plus the exact corners and edge midpoints:
// PixelToRay then Project returns the pixel.
double WorstRoundTripPx(const Camera& cam, int step) {
  std::vector<Eigen::Vector2d> pixels;
  for (int v = 0; v < cam.height; v += step)
    for (int u = 0; u < cam.width; u += step) pixels.emplace_back(u + 0.37, v + 0.61);
  const double w = cam.width - 1, h = cam.height - 1;
  for (const Eigen::Vector2d& uv :
       {Eigen::Vector2d(0, 0), Eigen::Vector2d(w, 0), Eigen::Vector2d(0, h), Eigen::Vector2d(w, h),
        Eigen::Vector2d(-0.5, -0.5), Eigen::Vector2d(w + 0.5, h + 0.5), Eigen::Vector2d(w / 2, 0),
        Eigen::Vector2d(0, h / 2), Eigen::Vector2d(cam.cx, cam.cy)})
    pixels.push_back(uv);
  double worst = 0;
  for (const Eigen::Vector2d& uv : pixels) {
    const Eigen::Vector3d ray = cam.PixelToRay(uv);
    Eigen::Vector2d back;
    EXPECT_TRUE(cam.Project(ray, &back))
        << "pixel " << uv.transpose() << " ray " << ray.transpose() << " max_r2 " << cam.max_r2;
    worst = std::max(worst, (back - uv).norm());
    // Scaling the ray must not matter.
    Eigen::Vector2d scaled;
    EXPECT_TRUE(cam.Project(Eigen::Vector3d(7.5 * ray), &scaled));
    worst = std::max(worst, (scaled - uv).norm());
  }
  return worst;
}

TEST(CameraTest, RoundTripStrongBarrelDistortion) {
  const Camera cam =
      MakeCamera(DistortionModel::kPlumbBob, {-0.3, 0.1, 0, 0, 0}, 1280, 960, 600, 600, 640, 480);
  EXPECT_LT(WorstRoundTripPx(cam, 16), 1e-6);
  const Camera tangential = MakeCamera(DistortionModel::kPlumbBob, {-0.3, 0.1, 2e-3, -1.5e-3, 0},
                                       1280, 960, 600, 600, 640, 480);
  EXPECT_LT(WorstRoundTripPx(tangential, 16), 1e-6);
}

TEST(CameraTest, RoundTripRationalAndEquidistant) {
  const Camera rational = MakeCamera(DistortionModel::kRationalPolynomial,
                                     {0.12, -0.02, 4e-4, -2e-4, 0.001, 0.38, -0.01, 0.004}, 1280,
                                     960, 1000, 1005, 641.5, 478.25);
  EXPECT_LT(WorstRoundTripPx(rational, 16), 1e-6);
  const Camera fisheye = MakeCamera(DistortionModel::kEquidistant, {-0.013, 0.021, -0.0061, 0.0009},
                                    1280, 1024, 600, 601, 640.7, 511.2);
  EXPECT_LT(WorstRoundTripPx(fisheye, 16), 1e-6);
}

std::filesystem::path OpencalibDir() {
  for (const std::filesystem::path& dir :
       {std::filesystem::path(LIMNER_TEST_DATA_DIR) / "opencalib",
        std::filesystem::path("/work/shared/data/opencalib")})
    if (std::filesystem::exists(dir / "ours1" / "camera.yaml")) return dir;
  return {};
}

TEST(CameraTest, RoundTripRealCalibrations) {
  const std::filesystem::path dir = OpencalibDir();
  if (dir.empty()) GTEST_SKIP() << "opencalib data not found";
  for (const char* scene : {"ours1", "ours2", "ours3", "manual0"}) {
    const std::filesystem::path path = dir / scene / "camera.yaml";
    if (!std::filesystem::exists(path)) continue;
    const Camera cam = ReadCameraYaml(path.string(), scene);
    EXPECT_LT(WorstRoundTripPx(cam, 24), 1e-6) << scene;
  }
}

TEST(CameraTest, FoldingPolynomialIsCutAtItsPeak) {
  // r_d = r (1 - 0.5 r^2) peaks at r = sqrt(2/3) and folds back: r = 1.2
  // would land at r_d = 0.336, inside the image.
  const Camera cam =
      MakeCamera(DistortionModel::kPlumbBob, {-0.5, 0, 0, 0, 0}, 640, 480, 500, 500, 320, 240);
  EXPECT_LE(cam.max_r2, 2.0 / 3.0 + 1e-3);
  EXPECT_GT(cam.max_r2, 0.6);
  Eigen::Vector2d uv;
  EXPECT_FALSE(cam.Project(Eigen::Vector3d(1.2, 0, 1), &uv));
  EXPECT_FALSE(cam.Project(Eigen::Vector3d(12, 3, 10), &uv));
  EXPECT_FALSE(cam.Project(Eigen::Vector3d(50, 0, 1), &uv));
  EXPECT_TRUE(cam.Project(Eigen::Vector3d(0.5, 0.2, 1), &uv));
  EXPECT_TRUE(cam.InImage(uv));
}

TEST(CameraTest, MildPolynomialKeepsPointsAtTheCorners) {
  const Camera cam = MakeCamera(DistortionModel::kPlumbBob, {-0.1192, 0.162, 0.00073985, 0.0014},
                                1920, 1200, 2152.8, 2155.5, 971.3, 605.9);
  const double corner2 =
      std::pow(1920 - 971.3, 2) / (2152.8 * 2152.8) + std::pow(1200 - 605.9, 2) / (2155.5 * 2155.5);
  EXPECT_GT(cam.max_r2, 1.5 * corner2);
}

TEST(CameraTest, RejectsPointsBehindAndOnThePlane) {
  const Camera cam = MakeCamera(DistortionModel::kPlumbBob, {0, 0, 0, 0, 0});
  Eigen::Vector2d uv;
  EXPECT_FALSE(cam.Project(Eigen::Vector3d(0, 0, -1), &uv));
  EXPECT_FALSE(cam.Project(Eigen::Vector3d(1, 1, 0), &uv));
  EXPECT_TRUE(cam.Project(Eigen::Vector3d(0, 0, 1), &uv));
  EXPECT_NEAR(uv.x(), cam.cx, 1e-12);
  EXPECT_NEAR(uv.y(), cam.cy, 1e-12);
}

TEST(CameraTest, InImageHonoursTheMargin) {
  const Camera cam = MakeCamera(DistortionModel::kPlumbBob, {0, 0, 0, 0, 0}, 100, 50);
  EXPECT_TRUE(cam.InImage(Eigen::Vector2d(0, 0)));
  EXPECT_TRUE(cam.InImage(Eigen::Vector2d(99, 49)));
  EXPECT_FALSE(cam.InImage(Eigen::Vector2d(99.01, 10)));
  EXPECT_FALSE(cam.InImage(Eigen::Vector2d(5, 10), 10));
  EXPECT_TRUE(cam.InImage(Eigen::Vector2d(10, 10), 10));
}

TEST(CameraTest, FinalizeRejectsInvalidFields) {
  Camera cam;
  cam.name = "bad";
  cam.width = 640;
  cam.height = 0;
  cam.fx = cam.fy = 500;
  EXPECT_THROW(cam.Finalize(), Error);
  cam.height = 480;
  cam.fx = -1;
  EXPECT_THROW(cam.Finalize(), Error);
  cam.fx = 500;
  cam.dist[1] = std::nan("");
  EXPECT_THROW(cam.Finalize(), Error);
  cam.dist[1] = 0;
  EXPECT_NO_THROW(cam.Finalize());
}

}  // namespace
}  // namespace limner
