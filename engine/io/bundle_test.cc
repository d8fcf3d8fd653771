#include "engine/io/bundle.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>

#include "engine/core/check.h"
#include "engine/io/camera_yaml.h"

namespace limner {
namespace {

namespace fs = std::filesystem;

template <typename Fn>
void ExpectError(Fn fn, std::initializer_list<std::string> fragments) {
  try {
    fn();
    ADD_FAILURE() << "no error thrown; expected one containing '" << *fragments.begin() << "'";
  } catch (const Error& e) {
    const std::string what = e.what();
    for (const std::string& f : fragments)
      EXPECT_NE(what.find(f), std::string::npos) << "message: " << what << "\nmissing: " << f;
  }
}

Camera TestCamera(const std::string& name, int width = 640) {
  Camera cam;
  cam.name = name;
  cam.width = width;
  cam.height = 480;
  cam.fx = cam.fy = 500;
  cam.cx = width / 2.0;
  cam.cy = 240;
  cam.dist[0] = -0.1;
  cam.Finalize();
  return cam;
}

// A bundle directory under the system temp dir, removed at the end.
class BundleDir {
 public:
  BundleDir() {
    std::string pattern = (fs::temp_directory_path() / "limner_bundle_XXXXXX").string();
    path_ = mkdtemp(pattern.data());
    fs::create_directories(path_ / "images");
  }
  ~BundleDir() {
    std::error_code ec;
    fs::remove_all(path_, ec);
  }
  const fs::path& path() const { return path_; }
  std::string str() const { return path_.string(); }
  void Write(const std::string& rel, const std::string& text) const {
    fs::create_directories((path_ / rel).parent_path());
    std::ofstream(path_ / rel, std::ios::binary) << text;
  }
  void Image(const std::string& name) const { Write("images/" + name, "not really a png"); }
  // The usual parts: a map, one camera, two images.
  void Basic() const {
    Write("map.ply", "ply\nformat ascii 1.0\nelement vertex 0\nend_header\n");
    Write("camera.yaml", CameraToYaml(TestCamera("front")));
    Image("a.png");
    Image("b.jpg");
  }

 private:
  fs::path path_;
};

const char* kExtrinsic =
    "T_sensor_camera: [0, 0, 1, 0.1,\n"
    "                  -1, 0, 0, 0.0,\n"
    "                  0, -1, 0, 0.2,\n"
    "                  0, 0, 0, 1]\n";

Rigid3d ExtrinsicPose() {
  Eigen::Matrix4d m;
  m << 0, 0, 1, 0.1, -1, 0, 0, 0, 0, -1, 0, 0.2, 0, 0, 0, 1;
  return Rigid3d::FromMatrix(m);
}

void ExpectNear(const Rigid3d& a, const Rigid3d& b, double tol) {
  EXPECT_LT(RotationDistanceDeg(a.rotation, b.rotation) * M_PI / 180.0, tol);
  EXPECT_LT((a.translation - b.translation).norm(), tol)
      << a.translation.transpose() << " vs " << b.translation.transpose();
}

TEST(BundleTest, ImagePosesForm) {
  BundleDir dir;
  dir.Basic();
  dir.Write("image_poses.txt",
            "# name tx ty tz qx qy qz qw\n"
            "b.jpg 1 2 3 0 0 0 1\n"
            "a.png 4 5 6 0 0 0.7071067811865476 0.7071067811865476\n");
  const Bundle bundle = LoadBundle(dir.str());
  EXPECT_EQ(bundle.dir, dir.str());
  EXPECT_EQ(bundle.map_path, (dir.path() / "map.ply").string());
  ASSERT_EQ(bundle.cameras.size(), 1u);
  ASSERT_TRUE(bundle.cameras.count("front"));  // from camera_name
  EXPECT_EQ(bundle.cameras.at("front").width, 640);
  ASSERT_EQ(bundle.images.size(), 2u);
  EXPECT_EQ(bundle.images[0].name, "b.jpg");  // listing order, not sorted
  EXPECT_EQ(bundle.images[1].name, "a.png");
  EXPECT_EQ(bundle.images[0].path, (dir.path() / "images" / "b.jpg").string());
  EXPECT_EQ(bundle.images[0].camera, "front");
  EXPECT_EQ(bundle.images[0].world_from_camera_coarse.translation, Eigen::Vector3d(1, 2, 3));
  EXPECT_NEAR(bundle.images[1].world_from_camera_coarse.rotation.z(), std::sqrt(0.5), 1e-15);
}

TEST(BundleTest, CameraWithoutNameIsCalledCamera) {
  BundleDir dir;
  dir.Basic();
  std::string yaml = CameraToYaml(TestCamera("front"));
  yaml.erase(yaml.find("camera_name: front\n"), std::string("camera_name: front\n").size());
  dir.Write("camera.yaml", yaml);
  dir.Write("image_poses.txt", "a.png 1 2 3 0 0 0 1\n");
  const Bundle bundle = LoadBundle(dir.str());
  ASSERT_TRUE(bundle.cameras.count("camera"));
  EXPECT_EQ(bundle.images[0].camera, "camera");
}

TEST(BundleTest, TrajectoryFormInterpolatesAndAppliesTheExtrinsic) {
  BundleDir dir;
  dir.Basic();
  dir.Image("c.png");
  // T_world_sensor: identity at t=100, then a 90 degree yaw about the
  // vertical axis through (1, 0, 0) while rising 2 m, at t=102.
  dir.Write("trajectory.txt",
            "# TUM\n"
            "100.0 0 0 0 0 0 0 1\n"
            "102.0 1 -1 2 0 0 0.7071067811865476 0.7071067811865476\n");
  dir.Write("images.txt",
            "# t name\n"
            "101.0 b.jpg\n"
            "102.0 a.png\n"
            "100.5 c.png front\n");
  dir.Write("extrinsic.yaml", kExtrinsic);
  const Bundle bundle = LoadBundle(dir.str());
  ASSERT_EQ(bundle.images.size(), 3u);
  EXPECT_EQ(bundle.images[0].name, "b.jpg");
  EXPECT_EQ(bundle.images[1].name, "a.png");
  EXPECT_EQ(bundle.images[2].name, "c.png");
  EXPECT_EQ(bundle.images[0].timestamp, 101.0);
  for (const BundleImage& image : bundle.images) EXPECT_EQ(image.camera, "front");

  const Rigid3d T_sensor_camera = ExtrinsicPose();
  // Halfway: 45 degrees about the same axis, 1 m up.
  const double h = std::sqrt(0.5);
  const Rigid3d mid(Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 4, Eigen::Vector3d::UnitZ())),
                    Eigen::Vector3d(1 - h, -h, 1));
  ExpectNear(bundle.images[0].world_from_camera_coarse, mid * T_sensor_camera, 1e-12);
  // Check one composed value by hand too: the camera origin is the sensor's
  // (0.1, 0, 0.2) seen from the world.
  const Eigen::Vector3d cam_origin = bundle.images[0].world_from_camera_coarse.translation;
  const Eigen::Vector3d expected_origin =
      Eigen::Vector3d(1 - h, -h, 1) + Eigen::Vector3d(0.1 * h, 0.1 * h, 0.2);
  EXPECT_LT((cam_origin - expected_origin).norm(), 1e-12);

  // Exactly at a sample.
  const Rigid3d end(Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitZ())),
                    Eigen::Vector3d(1, -1, 2));
  ExpectNear(bundle.images[1].world_from_camera_coarse, end * T_sensor_camera, 1e-12);
  // A quarter of the way.
  const Rigid3d quarter(Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 8, Eigen::Vector3d::UnitZ())),
                        Eigen::Vector3d(1 - std::cos(M_PI / 8), -std::sin(M_PI / 8), 0.5));
  ExpectNear(bundle.images[2].world_from_camera_coarse, quarter * T_sensor_camera, 1e-12);
}

TEST(BundleTest, ImagePosesTakePrecedence) {
  BundleDir dir;
  dir.Basic();
  dir.Write("image_poses.txt", "a.png 7 8 9 0 0 0 1\n");
  dir.Write("trajectory.txt", "0 0 0 0 0 0 0 1\n");
  dir.Write("images.txt", "0 b.jpg\n");
  dir.Write("extrinsic.yaml", kExtrinsic);
  const Bundle bundle = LoadBundle(dir.str());
  ASSERT_EQ(bundle.images.size(), 1u);
  EXPECT_EQ(bundle.images[0].name, "a.png");
  EXPECT_EQ(bundle.images[0].world_from_camera_coarse.translation, Eigen::Vector3d(7, 8, 9));
}

TEST(BundleTest, MissingImageNamesFileAndLine) {
  BundleDir dir;
  dir.Basic();
  dir.Write("image_poses.txt",
            "a.png 1 2 3 0 0 0 1\n"
            "# comment\n"
            "missing.png 1 2 3 0 0 0 1\n");
  ExpectError([&] { LoadBundle(dir.str()); },
              {(dir.path() / "image_poses.txt").string() + ":3", "'missing.png'", "not found"});

  BundleDir traj;
  traj.Basic();
  traj.Write("trajectory.txt", "0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n");
  traj.Write("images.txt", "0.5 a.png\n0.6 gone.jpg\n");
  traj.Write("extrinsic.yaml", kExtrinsic);
  ExpectError([&] { LoadBundle(traj.str()); },
              {(traj.path() / "images.txt").string() + ":2", "'gone.jpg'", "not found"});
}

TEST(BundleTest, MapFiles) {
  BundleDir two;
  two.Basic();
  two.Write("map.pcd", "# .PCD v0.7\n");
  two.Write("image_poses.txt", "a.png 1 2 3 0 0 0 1\n");
  ExpectError([&] { LoadBundle(two.str()); }, {"several map files", "map.ply", "map.pcd"});

  BundleDir none;
  none.Basic();
  fs::remove(none.path() / "map.ply");
  none.Write("image_poses.txt", "a.png 1 2 3 0 0 0 1\n");
  ExpectError([&] { LoadBundle(none.str()); }, {none.str(), "no map file"});
  none.Write("map.laz", "LASF");
  ExpectError([&] { LoadBundle(none.str()); }, {"map.laz", "LAZ"});
  fs::remove(none.path() / "map.laz");
  none.Write("map.las", "LASF");
  EXPECT_EQ(LoadBundle(none.str()).map_path, (none.path() / "map.las").string());
}

TEST(BundleTest, SeveralCameras) {
  BundleDir dir;
  dir.Write("map.pcd", "# .PCD v0.7\n");
  dir.Write("cameras/left.yaml", CameraToYaml(TestCamera("ignored_name", 640)));
  dir.Write("cameras/right.yaml", CameraToYaml(TestCamera("ignored_name", 800)));
  dir.Write("cameras/README.txt", "not a camera");
  dir.Image("l0.png");
  dir.Image("r0.png");
  dir.Write("trajectory.txt", "0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n");
  dir.Write("extrinsic.yaml", kExtrinsic);
  dir.Write("images.txt", "0.25 l0.png left\n0.75 r0.png right\n");
  const Bundle bundle = LoadBundle(dir.str());
  ASSERT_EQ(bundle.cameras.size(), 2u);
  EXPECT_EQ(bundle.cameras.at("left").width, 640);
  EXPECT_EQ(bundle.cameras.at("right").width, 800);
  EXPECT_EQ(bundle.cameras.at("right").name, "right");  // the file stem
  ASSERT_EQ(bundle.images.size(), 2u);
  EXPECT_EQ(bundle.images[0].camera, "left");
  EXPECT_EQ(bundle.images[1].camera, "right");
  EXPECT_NEAR(bundle.images[1].world_from_camera_coarse.translation.x(), 0.75 + 0.1, 1e-12);

  const std::string images_txt = (dir.path() / "images.txt").string();
  dir.Write("images.txt", "0.25 l0.png left\n0.75 r0.png\n");
  ExpectError([&] { LoadBundle(dir.str()); },
              {images_txt + ":2", "'r0.png'", "does not name its camera", "2 cameras"});
  dir.Write("images.txt", "0.25 l0.png left\n0.75 r0.png center\n");
  ExpectError([&] { LoadBundle(dir.str()); },
              {images_txt + ":2", "unknown camera 'center'", "left, right"});

  // image_poses.txt cannot name cameras.
  dir.Write("image_poses.txt", "l0.png 1 2 3 0 0 0 1\n");
  ExpectError([&] { LoadBundle(dir.str()); },
              {(dir.path() / "image_poses.txt").string() + ":1", "does not name its camera"});
  fs::remove(dir.path() / "image_poses.txt");

  // camera.yaml and cameras/ together; a clash of names is an error.
  dir.Write("images.txt", "0.25 l0.png left\n0.75 r0.png front\n");
  dir.Write("camera.yaml", CameraToYaml(TestCamera("front")));
  EXPECT_EQ(LoadBundle(dir.str()).cameras.size(), 3u);
  dir.Write("camera.yaml", CameraToYaml(TestCamera("left")));
  ExpectError([&] { LoadBundle(dir.str()); }, {"left.yaml", "camera 'left'", "twice"});
}

TEST(BundleTest, OneCameraInCamerasDirIsTheDefault) {
  BundleDir dir;
  dir.Write("map.ply", "ply\n");
  dir.Write("cameras/only.yaml", CameraToYaml(TestCamera("x")));
  dir.Image("a.png");
  dir.Write("image_poses.txt", "a.png 1 2 3 0 0 0 1\n");
  EXPECT_EQ(LoadBundle(dir.str()).images[0].camera, "only");
}

TEST(BundleTest, StructuralErrors) {
  ExpectError([] { LoadBundle("/nonexistent/bundle"); }, {"/nonexistent/bundle", "not a bundle"});

  BundleDir no_camera;
  no_camera.Write("map.ply", "ply\n");
  no_camera.Image("a.png");
  no_camera.Write("image_poses.txt", "a.png 1 2 3 0 0 0 1\n");
  ExpectError([&] { LoadBundle(no_camera.str()); }, {"no camera", "camera.yaml"});

  BundleDir no_poses;
  no_poses.Basic();
  ExpectError([&] { LoadBundle(no_poses.str()); }, {"image_poses.txt", "trajectory.txt"});
  no_poses.Write("trajectory.txt", "0 0 0 0 0 0 0 1\n");
  no_poses.Write("images.txt", "0 a.png\n");
  ExpectError([&] { LoadBundle(no_poses.str()); }, {"missing extrinsic.yaml"});

  BundleDir empty;
  empty.Basic();
  empty.Write("image_poses.txt", "# nothing yet\n");
  ExpectError([&] { LoadBundle(empty.str()); }, {"image_poses.txt", "no images"});

  BundleDir no_images_dir;
  no_images_dir.Basic();
  fs::remove_all(no_images_dir.path() / "images");
  no_images_dir.Write("image_poses.txt", "a.png 1 2 3 0 0 0 1\n");
  ExpectError([&] { LoadBundle(no_images_dir.str()); }, {"images", "missing"});

  BundleDir bad_camera;
  bad_camera.Basic();
  bad_camera.Write("camera.yaml", "image_width: 640\n");
  bad_camera.Write("image_poses.txt", "a.png 1 2 3 0 0 0 1\n");
  ExpectError([&] { LoadBundle(bad_camera.str()); },
              {(bad_camera.path() / "camera.yaml").string() + ":1", "image_height"});
}

TEST(BundleTest, ImageNamesMustStayInsideImages) {
  BundleDir dir;
  dir.Basic();
  dir.Write("secret.png", "x");
  dir.Write("image_poses.txt", "a.png 1 2 3 0 0 0 1\n../secret.png 1 2 3 0 0 0 1\n");
  ExpectError([&] { LoadBundle(dir.str()); },
              {(dir.path() / "image_poses.txt").string() + ":2", "'../secret.png'"});
  dir.Write("image_poses.txt", "images/a.png 1 2 3 0 0 0 1\n");
  ExpectError([&] { LoadBundle(dir.str()); }, {":1", "'images/a.png'"});
  dir.Write("image_poses.txt", ".. 1 2 3 0 0 0 1\n");
  ExpectError([&] { LoadBundle(dir.str()); }, {":1", "'..'"});
}

TEST(BundleTest, ImageOutsideTheTrajectory) {
  BundleDir dir;
  dir.Basic();
  dir.Write("trajectory.txt", "10 0 0 0 0 0 0 1\n11 1 0 0 0 0 0 1\n");
  dir.Write("extrinsic.yaml", kExtrinsic);
  dir.Write("images.txt", "10.5 a.png\n12.5 b.jpg\n");
  ExpectError([&] { LoadBundle(dir.str()); },
              {(dir.path() / "images.txt").string() + ":2", "'b.jpg'", "outside the trajectory"});
  // Slightly past the end is extrapolated at constant velocity.
  dir.Write("images.txt", "10.5 a.png\n11.05 b.jpg\n");
  const Bundle bundle = LoadBundle(dir.str());
  EXPECT_NEAR(bundle.images[1].world_from_camera_coarse.translation.x(), 1.05 + 0.1, 1e-12);
}

TEST(BundleTest, ErrorsFromThePoseFilesPropagate) {
  BundleDir dir;
  dir.Basic();
  dir.Write("trajectory.txt", "10 0 0 0 0 0 0 1\n9 1 0 0 0 0 0 1\n");
  dir.Write("extrinsic.yaml", kExtrinsic);
  dir.Write("images.txt", "10.5 a.png\n");
  ExpectError([&] { LoadBundle(dir.str()); },
              {(dir.path() / "trajectory.txt").string() + ":2", "timestamp"});
  dir.Write("trajectory.txt", "10 0 0 0 0 0 0 1\n11 1 0 0 0 0 0 1\n");
  dir.Write("extrinsic.yaml", "T_sensor_camera: [1, 0, 0]\n");
  ExpectError([&] { LoadBundle(dir.str()); },
              {(dir.path() / "extrinsic.yaml").string() + ":1", "16 numbers"});
}

fs::path OpencalibDir() {
  for (const fs::path& dir :
       {fs::path(LIMNER_TEST_DATA_DIR) / "opencalib", fs::path("/work/shared/data/opencalib")})
    if (fs::exists(dir / "ours1" / "camera.yaml")) return dir;
  return {};
}

TEST(BundleTest, LoadsTheRealOpenCalibBundles) {
  const fs::path dir = OpencalibDir();
  if (dir.empty()) GTEST_SKIP() << "opencalib data not found";
  for (const char* scene : {"ours1", "ours2", "ours3", "manual0"}) {
    if (!fs::exists(dir / scene)) continue;
    const Bundle bundle = LoadBundle((dir / scene).string());
    EXPECT_EQ(bundle.map_path, (dir / scene / "map.pcd").string());
    ASSERT_EQ(bundle.cameras.size(), 1u) << scene;
    ASSERT_EQ(bundle.images.size(), 1u) << scene;
    EXPECT_EQ(bundle.images[0].camera, bundle.cameras.begin()->first);
  }
}

}  // namespace
}  // namespace limner
