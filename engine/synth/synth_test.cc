// The synthetic bundle (`limner synth`): a tiny bundle in a temp dir checked
// for its files, counts, pose perturbation bounds, map/ground-truth agreement,
// image-vs-ground-truth color agreement, determinism and option validation.
#include "engine/synth/synth.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "engine/core/camera.h"
#include "engine/core/check.h"
#include "engine/io/camera_yaml.h"
#include "engine/io/point_reader.h"
#include "engine/io/pose_io.h"
#include "engine/synth/rig_path.h"
#include "engine/synth/street_layout.h"
#include "engine/synth/synth_scene.h"
#include "engine/synth/synth_texture.h"

namespace limner::synth {
namespace {

namespace fs = std::filesystem;

struct TruthRow {
  Eigen::Vector3d p;
  uint8_t rgb[3];
  uint8_t visible;
};

std::vector<TruthRow> ReadColorsPly(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  EXPECT_TRUE(in.good()) << path;
  std::string line;
  uint64_t n = 0;
  std::vector<std::string> props;
  std::getline(in, line);
  EXPECT_EQ(line, "ply");
  while (std::getline(in, line) && line != "end_header") {
    if (line.rfind("element vertex ", 0) == 0) n = std::stoull(line.substr(15));
    if (line.rfind("property ", 0) == 0) props.push_back(line);
    if (line.rfind("format ", 0) == 0) {
      EXPECT_EQ(line, "format binary_little_endian 1.0");
    }
  }
  const std::vector<std::string> expected = {"property double x",
                                             "property double y",
                                             "property double z",
                                             "property uchar red",
                                             "property uchar green",
                                             "property uchar blue",
                                             "property uchar visible_images"};
  EXPECT_EQ(props, expected);
  std::vector<TruthRow> rows(n);
  for (TruthRow& r : rows) {
    char buf[28];
    in.read(buf, sizeof(buf));
    std::memcpy(r.p.data(), buf, 24);
    std::memcpy(r.rgb, buf + 24, 3);
    r.visible = static_cast<uint8_t>(buf[27]);
  }
  EXPECT_TRUE(in.good());
  in.peek();
  EXPECT_TRUE(in.eof()) << "trailing bytes in " << path;
  return rows;
}

std::map<std::string, double> ReadExposure(const std::string& path) {
  std::ifstream in(path);
  std::map<std::string, double> gains;
  std::string name;
  double gain;
  while (in >> name >> gain) gains[name] = gain;
  return gains;
}

std::string Slurp(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

SynthOptions TinyOptions() {
  SynthOptions o;
  o.seed = 7;
  o.points = 20000;
  o.images = 3;
  o.width = 320;
  o.height = 256;
  o.path_length_m = 30;
  o.max_rotation_error_deg = 3.0;
  o.max_translation_error_m = 0.15;
  o.threads = 2;
  o.progress = false;
  return o;
}

class SynthBundleTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new fs::path(fs::temp_directory_path() /
                        ("limner_synth_test_" + std::to_string(::getpid())));
    fs::remove_all(*dir_);
    summary_ = WriteSynthBundle((*dir_ / "a").string(), TinyOptions());
  }
  static void TearDownTestSuite() {
    fs::remove_all(*dir_);
    delete dir_;
    dir_ = nullptr;
  }
  static fs::path Bundle() { return *dir_ / "a"; }

  static fs::path* dir_;
  static SynthSummary summary_;
};

fs::path* SynthBundleTest::dir_ = nullptr;
SynthSummary SynthBundleTest::summary_;

TEST_F(SynthBundleTest, WritesEveryFile) {
  const fs::path b = Bundle();
  for (const char* f :
       {"map.ply", "camera.yaml", "image_poses.txt", "images/img_0000.png", "images/img_0001.png",
        "images/img_0002.png", "ground_truth/reference_poses.txt", "ground_truth/colors.ply",
        "ground_truth/exposure.txt"}) {
    EXPECT_TRUE(fs::is_regular_file(b / f)) << f;
  }
  EXPECT_FALSE(fs::exists(b / "images/img_0003.png"));
  // No temporary files left behind.
  for (const auto& e : fs::recursive_directory_iterator(b)) {
    EXPECT_EQ(e.path().string().find(".tmp"), std::string::npos) << e.path();
  }
  EXPECT_EQ(summary_.images, 3);
  EXPECT_GE(summary_.points, 20000u);
  EXPECT_LT(summary_.points, 22000u);
}

TEST_F(SynthBundleTest, CameraAndImages) {
  const Camera cam = ReadCameraYaml((Bundle() / "camera.yaml").string(), "synth_cam");
  EXPECT_EQ(cam.width, 320);
  EXPECT_EQ(cam.height, 256);
  EXPECT_EQ(cam.model, DistortionModel::kPlumbBob);
  EXPECT_NEAR(cam.fx, 900.0 * 320 / 1280, 10);
  EXPECT_LT(cam.dist[0], -0.2);
  for (int i = 0; i < 3; ++i) {
    const cv::Mat img =
        cv::imread((Bundle() / "images" / ("img_000" + std::to_string(i) + ".png")).string(),
                   cv::IMREAD_COLOR);
    ASSERT_FALSE(img.empty());
    EXPECT_EQ(img.cols, 320);
    EXPECT_EQ(img.rows, 256);
    cv::Scalar mean, stddev;
    cv::meanStdDev(img, mean, stddev);
    EXPECT_GT(stddev[0], 15) << "image " << i << " looks flat";
  }
}

TEST_F(SynthBundleTest, CoarsePosesPerturbedWithinBounds) {
  const std::vector<NamedPose> ref =
      ReadImagePoses((Bundle() / "ground_truth/reference_poses.txt").string());
  const std::vector<NamedPose> coarse = ReadImagePoses((Bundle() / "image_poses.txt").string());
  ASSERT_EQ(ref.size(), 3u);
  ASSERT_EQ(coarse.size(), 3u);
  const auto gains = ReadExposure((Bundle() / "ground_truth/exposure.txt").string());
  ASSERT_EQ(gains.size(), 3u);
  for (size_t i = 0; i < ref.size(); ++i) {
    EXPECT_EQ(ref[i].name, coarse[i].name);
    const double rot = RotationDistanceDeg(ref[i].pose.rotation, coarse[i].pose.rotation);
    const double trans = (ref[i].pose.translation - coarse[i].pose.translation).norm();
    EXPECT_GT(rot, 0.0);
    EXPECT_LE(rot, 3.0 + 1e-6);
    EXPECT_GT(trans, 0.0);
    EXPECT_LE(trans, 0.15 + 1e-6);
    // Camera 1.5-2.5 m above the road, optical axis pitched slightly down.
    EXPECT_GE(ref[i].pose.translation.z(), 1.5 - 1e-6);
    EXPECT_LE(ref[i].pose.translation.z(), 2.5 + 1e-6);
    const Eigen::Vector3d forward = ref[i].pose.rotation * Eigen::Vector3d::UnitZ();
    EXPECT_LT(forward.z(), 0.0);
    EXPECT_GT(std::abs(forward.y()), 0.6) << "cameras look mostly sideways";
    ASSERT_TRUE(gains.count(ref[i].name));
    EXPECT_GE(gains.at(ref[i].name), 0.9 - 1e-9);
    EXPECT_LE(gains.at(ref[i].name), 1.1 + 1e-9);
  }
}

TEST_F(SynthBundleTest, MapAndGroundTruthAgree) {
  const PointCloud map = ReadMap((Bundle() / "map.ply").string());
  const std::vector<TruthRow> truth =
      ReadColorsPly((Bundle() / "ground_truth/colors.ply").string());
  ASSERT_EQ(map.size(), summary_.points);
  ASSERT_EQ(truth.size(), map.size());
  ASSERT_EQ(map.intensity.size(), map.size());
  ASSERT_EQ(map.timestamp.size(), map.size());
  std::set<uint32_t> colors;
  double sum_r = 0, sum_r2 = 0;
  double sum_i = 0, sum_l = 0, sum_il = 0, sum_i2 = 0, sum_l2 = 0;
  size_t visible = 0;
  for (size_t i = 0; i < map.size(); ++i) {
    ASSERT_EQ(map.positions[i], truth[i].p) << "row " << i;
    if (i > 0) {
      ASSERT_GE(map.timestamp[i], map.timestamp[i - 1]) << "map not in time order";
    }
    const TruthRow& t = truth[i];
    colors.insert(t.rgb[0] << 16 | t.rgb[1] << 8 | t.rgb[2]);
    sum_r += t.rgb[0];
    sum_r2 += t.rgb[0] * t.rgb[0];
    const double lum = 0.299 * t.rgb[0] + 0.587 * t.rgb[1] + 0.114 * t.rgb[2];
    const double in = map.intensity[i];
    EXPECT_GE(in, 0.0);
    EXPECT_LE(in, 255.0);
    sum_i += in, sum_l += lum, sum_il += in * lum, sum_i2 += in * in, sum_l2 += lum * lum;
    EXPECT_LE(t.visible, 3);
    if (t.visible > 0) ++visible;
    EXPECT_GT(t.p.z(), -0.1);
    EXPECT_LT(t.p.z(), 16.0);
  }
  const double n = static_cast<double>(map.size());
  EXPECT_GT(colors.size(), 500u) << "true colors hardly vary";
  EXPECT_GT(std::sqrt(sum_r2 / n - (sum_r / n) * (sum_r / n)), 20.0);
  const double cov = sum_il / n - (sum_i / n) * (sum_l / n);
  const double corr =
      cov / std::sqrt((sum_i2 / n - sum_i * sum_i / n / n) * (sum_l2 / n - sum_l * sum_l / n / n));
  EXPECT_GT(corr, 0.3) << "intensity should correlate with luminance";
  EXPECT_LT(corr, 0.99) << "intensity should not be the luminance";
  EXPECT_GT(visible, map.size() / 10) << "too few points seen by any image";
  EXPECT_LT(map.timestamp.back() - map.timestamp.front(), 1000.0);
}

// Points the ground truth calls visible in every image they project into
// must show their true color (times the image's gain) in those images.
TEST_F(SynthBundleTest, ImagesShowTrueColors) {
  const Camera cam = ReadCameraYaml((Bundle() / "camera.yaml").string(), "synth_cam");
  const std::vector<NamedPose> ref =
      ReadImagePoses((Bundle() / "ground_truth/reference_poses.txt").string());
  const auto gains = ReadExposure((Bundle() / "ground_truth/exposure.txt").string());
  const std::vector<TruthRow> truth =
      ReadColorsPly((Bundle() / "ground_truth/colors.ply").string());
  std::vector<cv::Mat> images;
  for (const NamedPose& p : ref) {
    images.push_back(cv::imread((Bundle() / "images" / p.name).string(), cv::IMREAD_COLOR));
    ASSERT_FALSE(images.back().empty());
  }
  const std::vector<NamedPose> coarse = ReadImagePoses((Bundle() / "image_poses.txt").string());
  std::vector<double> diffs, coarse_diffs;
  size_t checked_points = 0;
  for (const TruthRow& t : truth) {
    if (t.visible == 0) continue;
    std::vector<std::pair<int, Eigen::Vector2d>> inside;
    for (size_t k = 0; k < ref.size(); ++k) {
      const Eigen::Vector3d pc = ref[k].pose.Inverse() * t.p;
      Eigen::Vector2d uv;
      if (pc.z() > 0.05 && cam.Project(pc, &uv) && cam.InImage(uv)) inside.emplace_back(k, uv);
    }
    ASSERT_GE(inside.size(), t.visible);
    if (inside.size() != t.visible) continue;  // occluded in some: cannot tell which
    ++checked_points;
    for (const auto& [k, uv] : inside) {
      const int u = static_cast<int>(std::lround(uv.x())),
                v = static_cast<int>(std::lround(uv.y()));
      const cv::Vec3b bgr = images[k].at<cv::Vec3b>(v, u);
      const double g = gains.at(ref[k].name);
      for (int c = 0; c < 3; ++c) diffs.push_back(std::abs(bgr[2 - c] - g * t.rgb[c]));
      // The same with the coarse pose: the perturbation must be visible.
      const Eigen::Vector3d pc = coarse[k].pose.Inverse() * t.p;
      Eigen::Vector2d cuv;
      if (pc.z() > 0.05 && cam.Project(pc, &cuv) && cam.InImage(cuv)) {
        const cv::Vec3b cbgr = images[k].at<cv::Vec3b>(static_cast<int>(std::lround(cuv.y())),
                                                       static_cast<int>(std::lround(cuv.x())));
        for (int c = 0; c < 3; ++c) coarse_diffs.push_back(std::abs(cbgr[2 - c] - g * t.rgb[c]));
      }
    }
  }
  ASSERT_GT(checked_points, 1000u);
  std::nth_element(diffs.begin(), diffs.begin() + diffs.size() / 2, diffs.end());
  const double median = diffs[diffs.size() / 2];
  EXPECT_LT(median, 12.0);
  std::nth_element(diffs.begin(), diffs.begin() + diffs.size() * 3 / 4, diffs.end());
  EXPECT_LT(diffs[diffs.size() * 3 / 4], 30.0);
  ASSERT_GT(coarse_diffs.size(), diffs.size() / 2);
  std::nth_element(coarse_diffs.begin(), coarse_diffs.begin() + coarse_diffs.size() / 2,
                   coarse_diffs.end());
  EXPECT_GT(coarse_diffs[coarse_diffs.size() / 2], median + 3.0)
      << "coarse poses should visibly misplace the colors";
}

TEST_F(SynthBundleTest, DeterministicForASeedWhateverTheThreads) {
  SynthOptions o = TinyOptions();
  o.threads = 1;
  // Leftovers of an earlier, larger bundle are removed; other files are kept.
  fs::create_directories(*dir_ / "b/images");
  std::ofstream(*dir_ / "b/images/img_0009.png") << "stale";
  std::ofstream(*dir_ / "b/images/notes.txt") << "mine";
  const SynthSummary again = WriteSynthBundle((*dir_ / "b").string(), o);
  EXPECT_FALSE(fs::exists(*dir_ / "b/images/img_0009.png"));
  EXPECT_TRUE(fs::exists(*dir_ / "b/images/notes.txt"));
  EXPECT_EQ(again.points, summary_.points);
  for (const char* f : {"map.ply", "camera.yaml", "image_poses.txt", "images/img_0000.png",
                        "images/img_0002.png", "ground_truth/reference_poses.txt",
                        "ground_truth/colors.ply", "ground_truth/exposure.txt"}) {
    EXPECT_TRUE(Slurp(Bundle() / f) == Slurp(*dir_ / "b" / f)) << f << " differs";
  }
  // Another seed gives another street.
  o.seed = 8;
  o.ground_truth_visibility = false;
  WriteSynthBundle((*dir_ / "c").string(), o);
  EXPECT_FALSE(Slurp(Bundle() / "images/img_0000.png") == Slurp(*dir_ / "c/images/img_0000.png"));
  const std::vector<TruthRow> truth = ReadColorsPly((*dir_ / "c/ground_truth/colors.ply").string());
  ASSERT_FALSE(truth.empty());
  for (const TruthRow& t : truth) ASSERT_EQ(t.visible, 255);
}

TEST(SynthOptionsTest, ValidateNamesTheOption) {
  auto expect_bad = [](const std::string& option, auto mutate) {
    SynthOptions o;
    mutate(o);
    try {
      o.Validate();
      ADD_FAILURE() << option << " accepted";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(option), std::string::npos) << e.what();
    }
  };
  EXPECT_NO_THROW(SynthOptions().Validate());
  expect_bad("points", [](SynthOptions& o) { o.points = 999; });
  expect_bad("images", [](SynthOptions& o) { o.images = 0; });
  expect_bad("path_length_m", [](SynthOptions& o) { o.path_length_m = 5; });
  expect_bad("path_length_m", [](SynthOptions& o) { o.path_length_m = NAN; });
  expect_bad("max_rotation_error_deg", [](SynthOptions& o) { o.max_rotation_error_deg = -1; });
  expect_bad("max_translation_error_m", [](SynthOptions& o) { o.max_translation_error_m = -0.1; });
  expect_bad("width", [](SynthOptions& o) { o.width = 32; });
  expect_bad("height", [](SynthOptions& o) { o.height = 9000; });
  expect_bad("exposure_spread", [](SynthOptions& o) { o.exposure_spread = 1.5; });
  expect_bad("noise_sigma", [](SynthOptions& o) { o.noise_sigma = -2; });
  expect_bad("range_noise_m", [](SynthOptions& o) { o.range_noise_m = -0.01; });
  expect_bad("threads", [](SynthOptions& o) { o.threads = -1; });
  EXPECT_THROW(WriteSynthBundle("/tmp/never_written",
                                [] {
                                  SynthOptions o;
                                  o.images = -3;
                                  return o;
                                }()),
               Error);
}

// Ray casting: hits are on the reported surface, the nearest one, and
// Occluded() agrees with Intersect().
TEST(SynthSceneTest, RayCastingIsConsistent) {
  const Scene scene = BuildStreetScene(40, 3);
  ASSERT_GT(scene.prims.size(), 20u);
  Hit hit;
  // Straight down from above the road hits the ground at z = 0.
  ASSERT_TRUE(scene.Intersect({5, 0.5, 2}, {0, 0, -1}, 100, &hit));
  EXPECT_EQ(hit.prim, -1);
  EXPECT_NEAR(hit.t, 2.0, 1e-12);
  // Sideways at 3 m height hits a facade (or something in front of it)
  // within the street's width.
  ASSERT_TRUE(scene.Intersect({10, 0, 3}, {0, 1, 0}, 100, &hit));
  EXPECT_GE(hit.prim, 0);
  EXPECT_LT(hit.t, 11.0);
  EXPECT_LT(hit.normal.dot(Eigen::Vector3d::UnitY()), 0.0);
  // Random rays from the path: the same scene indexed as one single grid cell
  // (every primitive tested for every ray) gives the same hits.
  Scene brute = scene;
  brute.BuildIndex(1e4);
  uint64_t state = 12345;
  auto uniform = [&] {
    state = state * 6364136223846793005ull + 1442695040888963407ull;
    return static_cast<double>(state >> 11) * 0x1.0p-53;
  };
  int hits = 0;
  for (int i = 0; i < 2000; ++i) {
    const Eigen::Vector3d o(uniform() * 40, uniform() * 2 - 1, 0.5 + 2 * uniform());
    Eigen::Vector3d d(uniform() * 2 - 1, uniform() * 2 - 1, uniform() * 1.2 - 0.7);
    d.normalize();
    const bool found = scene.Intersect(o, d, 80, &hit);
    EXPECT_EQ(found, scene.Occluded(o, d, 80));
    Hit reference;
    ASSERT_EQ(found, brute.Intersect(o, d, 80, &reference));
    if (!found) continue;
    EXPECT_EQ(hit.prim, reference.prim);
    EXPECT_EQ(hit.face, reference.face);
    EXPECT_NEAR(hit.t, reference.t, 1e-9);
    ++hits;
    EXPECT_NEAR((hit.point - (o + hit.t * d)).norm(), 0, 1e-9);
    EXPECT_NEAR(hit.normal.norm(), 1.0, 1e-9);
    EXPECT_LE(d.dot(hit.normal), 1e-9) << "hit a back face";
    EXPECT_FALSE(scene.Occluded(o, d, hit.t - 1e-6)) << "something closer was missed";
    const SurfaceSample s = Shade(scene, hit);
    for (int c = 0; c < 3; ++c) {
      EXPECT_GE(s.rgb[c], 0.0f);
      EXPECT_LE(s.rgb[c], 255.0f);
    }
  }
  EXPECT_GT(hits, 1000);
}

TEST(SynthRigTest, ServoTiltsTheLidarRelativeToTheCameras) {
  const RigPath rig(60, 50, 1);
  double min_angle = 0, max_angle = 0;
  for (double t = 0; t < 50; t += 0.05) {
    min_angle = std::min(min_angle, rig.ServoAngle(t));
    max_angle = std::max(max_angle, rig.ServoAngle(t));
  }
  EXPECT_NEAR(max_angle * 180 / M_PI, 45, 0.5);
  EXPECT_NEAR(min_angle * 180 / M_PI, -45, 0.5);
  // The carrier moves forward along +x over the whole path.
  EXPECT_NEAR(rig.WorldFromBase(0).translation.x(), 0, 1e-9);
  EXPECT_NEAR(rig.WorldFromBase(50).translation.x(), 60, 1e-9);
  for (double t = 0.5; t < 50; t += 0.5) {
    EXPECT_GT(rig.WorldFromBase(t).translation.x(), rig.WorldFromBase(t - 0.5).translation.x());
    EXPECT_LT(std::abs(rig.WorldFromBase(t).translation.y()), 0.5);
  }
  const Eigen::Quaterniond q = CameraOrientation(M_PI / 2, 0, 0);
  EXPECT_TRUE((q * Eigen::Vector3d::UnitZ()).isApprox(Eigen::Vector3d::UnitY(), 1e-12));
  EXPECT_TRUE((q * Eigen::Vector3d::UnitY()).isApprox(-Eigen::Vector3d::UnitZ(), 1e-12));
  EXPECT_TRUE((q * Eigen::Vector3d::UnitX()).isApprox(Eigen::Vector3d::UnitX(), 1e-12));
}

}  // namespace
}  // namespace limner::synth
