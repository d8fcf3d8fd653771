#include "engine/io/pose_io.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>

#include "engine/core/check.h"
#include "tests/support/temp_dir.h"

namespace limner {
namespace {

using limner::testing::TempDir;

namespace fs = std::filesystem;

Eigen::Quaterniond AxisAngle(double angle, const Eigen::Vector3d& axis) {
  return Eigen::Quaterniond(Eigen::AngleAxisd(angle, axis.normalized()));
}

void ExpectNear(const Rigid3d& a, const Rigid3d& b, double tol) {
  EXPECT_LT(RotationDistanceDeg(a.rotation, b.rotation) * M_PI / 180.0, tol);
  EXPECT_LT((a.translation - b.translation).norm(), tol)
      << a.translation.transpose() << " vs " << b.translation.transpose();
}

// Runs fn, expects a limner::Error, and checks that its message contains
// every fragment.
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

// ---- image_poses.txt ----

TEST(PoseIoTest, ParsesImagePosesWithCommentsBlankLinesAndCrlf) {
  const std::string text =
      "# coarse poses\n"
      "\n"
      "a.png 1 2 3 0 0 0 1\r\n"
      "  b.jpg\t-1.5 0 2e-3   0 0 0.7071067811865476 0.7071067811865476  # yaw 90\n"
      "c.png 0 0 0 0 0 0 2\n";  // quaternion of norm 2 is normalized
  const std::vector<NamedPose> poses = ParseImagePoses(text, "poses.txt");
  ASSERT_EQ(poses.size(), 3u);
  EXPECT_EQ(poses[0].name, "a.png");
  EXPECT_EQ(poses[1].name, "b.jpg");
  EXPECT_EQ(poses[2].name, "c.png");
  EXPECT_EQ(poses[0].pose.translation, Eigen::Vector3d(1, 2, 3));
  EXPECT_EQ(poses[1].pose.translation, Eigen::Vector3d(-1.5, 0, 2e-3));
  // Hamilton qx qy qz qw: a 90 degree yaw maps x to y.
  EXPECT_LT((poses[1].pose.rotation * Eigen::Vector3d(1, 0, 0) - Eigen::Vector3d(0, 1, 0)).norm(),
            1e-12);
  EXPECT_NEAR(poses[2].pose.rotation.norm(), 1.0, 1e-15);
  EXPECT_NEAR(poses[2].pose.rotation.w(), 1.0, 1e-15);
}

TEST(PoseIoTest, ImagePosesErrorsNameFileLineAndField) {
  ExpectError([] { ParseImagePoses("a.png 1 2 3 0 0 0 1\n# c\nb.png 1 2 3 4\n", "p.txt"); },
              {"p.txt:3", "expected 8 fields", "got 5"});
  ExpectError([] { ParseImagePoses("a.png 1 2 3 0 0 0 1 9\n", "p.txt"); },
              {"p.txt:1", "expected 8 fields", "got 9"});
  ExpectError([] { ParseImagePoses("\n\na.png 1 abc 3 0 0 0 1\n", "p.txt"); },
              {"p.txt:3", "'ty'", "'abc'"});
  ExpectError([] { ParseImagePoses("a.png 1 2 3 0 0 0 1x\n", "p.txt"); },
              {"p.txt:1", "'qw'", "'1x'"});
  ExpectError([] { ParseImagePoses("a.png 1 2 nan 0 0 0 1\n", "p.txt"); },
              {"p.txt:1", "'tz'", "not finite"});
  ExpectError([] { ParseImagePoses("a.png 1 2 3 0 0 0 inf\n", "p.txt"); },
              {"p.txt:1", "'qw'", "not finite"});
  ExpectError([] { ParseImagePoses("a.png 1 2 3 0 0 0 0\n", "p.txt"); },
              {"p.txt:1", "quaternion", "zero norm"});
  ExpectError([] { ParseImagePoses("a.png 1 2 3 0 0 0 1e-9\n", "p.txt"); },
              {"p.txt:1", "quaternion"});
  ExpectError(
      [] {
        ParseImagePoses("a.png 1 2 3 0 0 0 1\nb.png 0 0 0 0 0 0 1\na.png 1 2 3 0 0 0 1\n", "p.txt");
      },
      {"p.txt:3", "duplicate image 'a.png'", "line 1"});
  ExpectError([] { ParseImagePoses("sub/a.png 1 2 3 0 0 0 1\n", "p.txt"); },
              {"p.txt:1", "'sub/a.png'", "filename"});
  ExpectError([] { ParseImagePoses("x.png 0 0 0 0 0 0 1\n.. 1 2 3 0 0 0 1\n", "p.txt"); },
              {"p.txt:2", "'..'"});
  ExpectError([] { ParseImagePoses("..\\a.png 1 2 3 0 0 0 1\n", "p.txt"); }, {"p.txt:1"});
}

TEST(PoseIoTest, EmptyImagePosesIsEmpty) {
  EXPECT_TRUE(ParseImagePoses("", "p.txt").empty());
  EXPECT_TRUE(ParseImagePoses("# nothing\n\n   \n", "p.txt").empty());
}

TEST(PoseIoTest, FormatImagePosesRoundTrips) {
  std::mt19937 rng(5);
  std::normal_distribution<double> n(0, 1);
  std::vector<NamedPose> poses;
  for (int i = 0; i < 50; ++i) {
    NamedPose p;
    p.name = "img_" + std::to_string(i) + ".png";
    p.pose = Rigid3d(AxisAngle(3 * n(rng), Eigen::Vector3d(n(rng), n(rng), n(rng))),
                     Eigen::Vector3d(n(rng) * 1e5, n(rng) * 100, n(rng)));
    poses.push_back(p);
  }
  const std::string text = FormatImagePoses(poses);
  const std::vector<NamedPose> back = ParseImagePoses(text, "formatted");
  ASSERT_EQ(back.size(), poses.size());
  for (size_t i = 0; i < poses.size(); ++i) {
    EXPECT_EQ(back[i].name, poses[i].name);
    EXPECT_LT((back[i].pose.translation - poses[i].pose.translation).cwiseAbs().maxCoeff(), 0.6e-9);
    EXPECT_LT(RotationDistanceDeg(back[i].pose.rotation, poses[i].pose.rotation) * M_PI / 180,
              1e-11);
  }
  NamedPose bad;
  bad.name = "has space.png";
  EXPECT_THROW(FormatImagePoses({bad}), Error);
}

TEST(PoseIoTest, ReadsFilesAndNamesMissingOnes) {
  TempDir dir;
  const std::string path = dir.Write("image_poses.txt", "a.png 1 2 3 0 0 0 1\nb.png 1 2\n");
  ExpectError([&] { ReadImagePoses(path); }, {path + ":2", "expected 8 fields"});
  ExpectError([] { ReadImagePoses("/nonexistent/image_poses.txt"); },
              {"/nonexistent/image_poses.txt", "cannot open"});
  const std::string good = dir.Write("good.txt", "a.png 1 2 3 0 0 0 1\n");
  EXPECT_EQ(ReadImagePoses(good).size(), 1u);
}

fs::path OpencalibDir() {
  for (const fs::path& dir :
       {fs::path(LIMNER_TEST_DATA_DIR) / "opencalib", fs::path("/work/shared/data/opencalib")})
    if (fs::exists(dir / "ours1" / "image_poses.txt")) return dir;
  return {};
}

TEST(PoseIoTest, ReadsTheRealImagePoses) {
  const fs::path dir = OpencalibDir();
  if (dir.empty()) GTEST_SKIP() << "opencalib data not found";
  int scenes = 0;
  for (const char* scene : {"ours1", "ours2", "ours3", "manual0"}) {
    const fs::path path = dir / scene / "image_poses.txt";
    if (!fs::exists(path)) continue;
    const std::vector<NamedPose> poses = ReadImagePoses(path.string());
    ASSERT_EQ(poses.size(), 1u) << scene;
    EXPECT_EQ(poses[0].name.rfind("frame.", 0), 0u) << poses[0].name;
    EXPECT_NEAR(poses[0].pose.rotation.norm(), 1.0, 1e-12);
    ++scenes;
  }
  EXPECT_GT(scenes, 0);
  const std::vector<NamedPose> ours1 = ReadImagePoses((dir / "ours1" / "image_poses.txt").string());
  EXPECT_NEAR(ours1[0].pose.translation.x(), 0.0989425, 1e-9);
  EXPECT_NEAR(ours1[0].pose.rotation.w(), 0.523795373555, 1e-9);
}

// ---- trajectory.txt ----

TEST(PoseIoTest, ParsesTumTrajectory) {
  const std::vector<StampedPose> traj = ParseTrajectory(
      "# timestamp tx ty tz qx qy qz qw\n"
      "1700000000.100000 0 0 0 0 0 0 1\n"
      "1700000000.200000 1 0 0 0 0 0 1\n"
      "1700000000.300000 +2 0 0 0 0 0 1\n",
      "traj.txt");
  ASSERT_EQ(traj.size(), 3u);
  EXPECT_DOUBLE_EQ(traj[1].timestamp, 1700000000.2);
  EXPECT_EQ(traj[2].pose.translation.x(), 2.0);
}

TEST(PoseIoTest, TrajectoryErrors) {
  ExpectError([] { ParseTrajectory("1 0 0 0 0 0 0 1\n2 0 0 0 0 0 1\n", "t.txt"); },
              {"t.txt:2", "expected 8 fields", "got 7"});
  ExpectError([] { ParseTrajectory("1 0 0 0 0 0 0 1\n# x\n0.5 0 0 0 0 0 0 1\n", "t.txt"); },
              {"t.txt:3", "timestamp", "line 1", "increase"});
  ExpectError([] { ParseTrajectory("1 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n", "t.txt"); },
              {"t.txt:2", "timestamp"});
  ExpectError([] { ParseTrajectory("t0 0 0 0 0 0 0 1\n", "t.txt"); },
              {"t.txt:1", "'timestamp'", "'t0'"});
  ExpectError([] { ParseTrajectory("1 0 0 0 0 0 0 -nan\n", "t.txt"); },
              {"t.txt:1", "'qw'", "not finite"});
  ExpectError([] { ParseTrajectory("1 0 0 0 1e-8 0 0 0\n", "t.txt"); }, {"t.txt:1", "quaternion"});
}

// ---- images.txt ----

TEST(PoseIoTest, ParsesImageStamps) {
  const std::vector<ImageStamp> stamps =
      ParseImageStamps("# t name [camera]\n10.5 a.png\n11.25 b.png left\n9 c.png\n", "i.txt");
  ASSERT_EQ(stamps.size(), 3u);
  EXPECT_EQ(stamps[0].name, "a.png");
  EXPECT_EQ(stamps[0].camera, "");
  EXPECT_EQ(stamps[1].camera, "left");
  EXPECT_DOUBLE_EQ(stamps[1].timestamp, 11.25);
  EXPECT_EQ(stamps[2].name, "c.png");  // listing order kept, not sorted
}

TEST(PoseIoTest, ImageStampErrors) {
  ExpectError([] { ParseImageStamps("10 a.png\n11\n", "i.txt"); },
              {"i.txt:2", "expected 2 or 3 fields", "got 1"});
  ExpectError([] { ParseImageStamps("10 a.png left extra\n", "i.txt"); }, {"i.txt:1", "got 4"});
  ExpectError([] { ParseImageStamps("ten a.png\n", "i.txt"); },
              {"i.txt:1", "'timestamp'", "'ten'"});
  ExpectError([] { ParseImageStamps("1 a.png\n2 a.png\n", "i.txt"); },
              {"i.txt:2", "duplicate image 'a.png'"});
  ExpectError([] { ParseImageStamps("1 ../a.png\n", "i.txt"); }, {"i.txt:1", "'../a.png'"});
}

// ---- extrinsic.yaml ----

const char* kExtrinsicFlat =
    "# camera in the sensor frame\n"
    "T_sensor_camera: [0, 0, 1, 0.1,\n"
    "                  -1, 0, 0, 0.0,\n"
    "                  0, -1, 0, 0.2,\n"
    "                  0, 0, 0, 1]\n";

TEST(PoseIoTest, ParsesExtrinsicYamlForms) {
  const Rigid3d T = ParseExtrinsicYaml(kExtrinsicFlat, "e.yaml");
  // The camera's z (optical axis) is the sensor's x.
  EXPECT_LT((T.rotation * Eigen::Vector3d(0, 0, 1) - Eigen::Vector3d(1, 0, 0)).norm(), 1e-12);
  EXPECT_LT((T.rotation * Eigen::Vector3d(1, 0, 0) - Eigen::Vector3d(0, -1, 0)).norm(), 1e-12);
  EXPECT_EQ(T.translation, Eigen::Vector3d(0.1, 0, 0.2));

  const Rigid3d nested = ParseExtrinsicYaml(
      "T_sensor_camera:\n"
      "  rows: 4\n"
      "  cols: 4\n"
      "  data: [0, 0, 1, 0.1, -1, 0, 0, 0.0, 0, -1, 0, 0.2, 0, 0, 0, 1]\n",
      "e.yaml");
  ExpectNear(nested, T, 1e-15);

  const Rigid3d rows = ParseExtrinsicYaml(
      "T_sensor_camera:\n"
      "  - [0, 0, 1, 0.1]\n"
      "  - [-1, 0, 0, 0.0]\n"
      "  - [0, -1, 0, 0.2]\n"
      "  - [0, 0, 0, 1]\n",
      "e.yaml");
  ExpectNear(rows, T, 1e-15);

  // The inverse key is accepted and inverted.
  const Eigen::Matrix4d inv = T.Inverse().ToMatrix();
  std::ostringstream text;
  text.precision(17);
  text << "T_camera_sensor: [";
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) text << inv(r, c) << (r == 3 && c == 3 ? "]\n" : ", ");
  ExpectNear(ParseExtrinsicYaml(text.str(), "e.yaml"), T, 1e-12);

  // Rounded rotation entries (4 decimals) are orthonormalized, not refused.
  const Rigid3d rounded = ParseExtrinsicYaml(
      "T_sensor_camera: [0.7071, -0.7071, 0, 0, 0.7071, 0.7071, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]\n",
      "e.yaml");
  EXPECT_NEAR(RotationDistanceDeg(rounded.rotation, Eigen::Quaterniond::Identity()), 45.0, 1e-3);
}

TEST(PoseIoTest, ExtrinsicErrorsNameFileLineAndField) {
  ExpectError([] { ParseExtrinsicYaml("other: 1\n", "e.yaml"); },
              {"e.yaml:1", "'T_sensor_camera' is missing"});
  ExpectError(
      [] {
        ParseExtrinsicYaml("# c\nT_sensor_camera: [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]\n", "e.yaml");
      },
      {"e.yaml:2", "'T_sensor_camera'", "expected 16 numbers", "got 11"});
  ExpectError(
      [] {
        ParseExtrinsicYaml(
            "T_sensor_camera: [1, 0, 0, 0,\n  0, 1, x, 0,\n  0, 0, 1, 0,\n  0, 0, 0, 1]\n",
            "e.yaml");
      },
      {"e.yaml:2", "'T_sensor_camera[6]'", "'x'"});
  ExpectError(
      [] {
        ParseExtrinsicYaml("T_sensor_camera: [1, 0, 0, 0, 0, 1, 0, .nan, 0, 0, 1, 0, 0, 0, 0, 1]\n",
                           "e.yaml");
      },
      {"e.yaml:1", "'T_sensor_camera[7]'", "not finite"});
  ExpectError(
      [] {
        ParseExtrinsicYaml("T_sensor_camera: [2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]\n",
                           "e.yaml");
      },
      {"e.yaml:1", "not a rotation"});
  ExpectError(
      [] {
        ParseExtrinsicYaml("T_sensor_camera: [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1]\n",
                           "e.yaml");
      },
      {"e.yaml:1", "not a rotation"});
  ExpectError(
      [] {
        ParseExtrinsicYaml("T_sensor_camera: [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 1, 1]\n",
                           "e.yaml");
      },
      {"e.yaml:1", "last row"});
  ExpectError([] { ParseExtrinsicYaml("a: 1\nT_sensor_camera: [1, 2\nb: 3\n", "e.yaml"); },
              {"e.yaml:", "YAML syntax error"});
  ExpectError(
      [] {
        ParseExtrinsicYaml(
            "T_sensor_camera:\n  rows: 3\n  cols: 4\n  data: [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, "
            "0]\n",
            "e.yaml");
      },
      {"e.yaml:2", "'T_sensor_camera.rows'", "expected 4"});
  ExpectError([] { ParseExtrinsicYaml("T_sensor_camera:\n  rows: 4\n", "e.yaml"); },
              {"e.yaml:2", "'T_sensor_camera.data' is missing"});
  ExpectError([] { ParseExtrinsicYaml("- 1\n- 2\n", "e.yaml"); }, {"e.yaml:1", "T_sensor_camera"});
}

TEST(PoseIoTest, YamlSyntaxErrorLineIsOneBased) {
  try {
    ParseExtrinsicYaml("a: 1\nb: 2\nc: [1, 2\n", "e.yaml");
    FAIL() << "no error";
  } catch (const Error& e) {
    const std::string what = e.what();
    // yaml-cpp reports the unterminated flow sequence at or after line 3.
    EXPECT_TRUE(what.find("e.yaml:3:") != std::string::npos ||
                what.find("e.yaml:4:") != std::string::npos)
        << what;
  }
}

// ---- InterpolateTrajectory ----

std::vector<StampedPose> ScrewTrajectory() {
  // Constant body velocity: T(t) = Exp(t * xi) sampled irregularly.
  Eigen::Matrix<double, 6, 1> xi;
  xi << 1.0, 0.2, -0.1, 0.05, 0.1, 0.3;
  std::vector<StampedPose> traj;
  for (double t : {10.0, 10.1, 10.25, 10.3, 10.7, 11.0}) {
    StampedPose p;
    p.timestamp = t;
    p.pose = ExpSE3((t - 10.0) * xi);
    traj.push_back(p);
  }
  return traj;
}

TEST(PoseIoTest, InterpolationReturnsSamplesExactly) {
  const std::vector<StampedPose> traj = ScrewTrajectory();
  for (const StampedPose& p : traj) {
    const Rigid3d T = InterpolateTrajectory(traj, p.timestamp);
    EXPECT_EQ(T.translation, p.pose.translation);
    EXPECT_EQ(T.rotation.coeffs(), p.pose.rotation.coeffs());
  }
}

TEST(PoseIoTest, InterpolationFollowsAScrewMotionExactly) {
  const std::vector<StampedPose> traj = ScrewTrajectory();
  Eigen::Matrix<double, 6, 1> xi;
  xi << 1.0, 0.2, -0.1, 0.05, 0.1, 0.3;
  for (double t : {10.01, 10.05, 10.2, 10.26, 10.5, 10.99})
    ExpectNear(InterpolateTrajectory(traj, t), ExpSE3((t - 10.0) * xi), 1e-9);
}

TEST(PoseIoTest, InterpolationOutsideTheTrajectory) {
  const std::vector<StampedPose> traj = ScrewTrajectory();
  ExpectError([&] { InterpolateTrajectory(traj, 9.99); }, {"outside the trajectory"});
  ExpectError([&] { InterpolateTrajectory(traj, 11.2, 0.1); }, {"outside the trajectory"});
  Eigen::Matrix<double, 6, 1> xi;
  xi << 1.0, 0.2, -0.1, 0.05, 0.1, 0.3;
  // Within the allowed margin the end segments are extrapolated at constant
  // velocity, which is exact for this motion.
  ExpectNear(InterpolateTrajectory(traj, 9.95, 0.1), ExpSE3(-0.05 * xi), 1e-9);
  ExpectNear(InterpolateTrajectory(traj, 11.05, 0.1), ExpSE3(1.05 * xi), 1e-9);
  ExpectError([] { InterpolateTrajectory({}, 1.0); }, {"empty trajectory"});
  const std::vector<StampedPose> one = {traj[2]};
  ExpectNear(InterpolateTrajectory(one, 10.25), traj[2].pose, 1e-12);
  ExpectNear(InterpolateTrajectory(one, 10.26, 0.05), traj[2].pose, 1e-12);
  ExpectError([&] { InterpolateTrajectory(one, 10.26); }, {"outside"});
}

TEST(PoseIoTest, InterpolationBetweenHandComputedSamples) {
  // Yaw by 90 degrees about the vertical axis through (1, 0, 0) while rising
  // by 2 m: halfway is 45 degrees about the same axis, 1 m up.
  StampedPose a, b;
  a.timestamp = 0;
  b.timestamp = 2;
  const Eigen::Quaterniond r90 = AxisAngle(M_PI / 2, Eigen::Vector3d::UnitZ());
  const Eigen::Vector3d c(1, 0, 0);
  b.pose = Rigid3d(r90, c - r90 * c + Eigen::Vector3d(0, 0, 2));
  const Rigid3d mid = InterpolateTrajectory({a, b}, 1.0);
  const double h = std::sqrt(0.5);
  EXPECT_NEAR(RotationDistanceDeg(mid.rotation, AxisAngle(M_PI / 4, Eigen::Vector3d::UnitZ())), 0.0,
              1e-9);
  EXPECT_LT((mid.translation - Eigen::Vector3d(1 - h, -h, 1)).norm(), 1e-12);
}

}  // namespace
}  // namespace limner
