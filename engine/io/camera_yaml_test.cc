#include "engine/io/camera_yaml.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <regex>

#include "engine/core/check.h"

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

// The OpenCalib file, line by line (line numbers matter to the tests):
const char* kRos =
    "image_width: 1920\n"                                                                // 1
    "image_height: 1200\n"                                                               // 2
    "camera_name: center_camera\n"                                                       // 3
    "camera_matrix:\n"                                                                   // 4
    "  rows: 3\n"                                                                        // 5
    "  cols: 3\n"                                                                        // 6
    "  data: [2152.8, 0.0, 971.3, 0.0, 2155.5, 605.9, 0.0, 0.0, 1.0]\n"                  // 7
    "distortion_model: plumb_bob\n"                                                      // 8
    "distortion_coefficients:\n"                                                         // 9
    "  rows: 1\n"                                                                        // 10
    "  cols: 4\n"                                                                        // 11
    "  data: [-0.1192, 0.162, 0.00073985, 0.0014]\n"                                     // 12
    "rectification_matrix:\n"                                                            // 13
    "  rows: 3\n"                                                                        // 14
    "  cols: 3\n"                                                                        // 15
    "  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]\n"                            // 16
    "projection_matrix:\n"                                                               // 17
    "  rows: 3\n"                                                                        // 18
    "  cols: 4\n"                                                                        // 19
    "  data: [2152.8, 0.0, 971.3, 0.0, 0.0, 2155.5, 605.9, 0.0, 0.0, 0.0, 1.0, 0.0]\n";  // 20

// kRos with the text `from` (which must occur) replaced by `to`.
std::string Edit(const std::string& from, const std::string& to) {
  std::string text = kRos;
  const size_t pos = text.find(from);
  EXPECT_NE(pos, std::string::npos) << from;
  if (pos != std::string::npos) text.replace(pos, from.size(), to);
  return text;
}

TEST(CameraYamlTest, ParsesRosCameraInfo) {
  const Camera cam = ParseCameraYaml(kRos, "cam.yaml", "");
  EXPECT_EQ(cam.name, "center_camera");
  EXPECT_EQ(cam.width, 1920);
  EXPECT_EQ(cam.height, 1200);
  EXPECT_EQ(cam.fx, 2152.8);
  EXPECT_EQ(cam.fy, 2155.5);
  EXPECT_EQ(cam.cx, 971.3);
  EXPECT_EQ(cam.cy, 605.9);
  EXPECT_EQ(cam.model, DistortionModel::kPlumbBob);
  EXPECT_EQ(cam.dist[0], -0.1192);
  EXPECT_EQ(cam.dist[3], 0.0014);
  EXPECT_EQ(cam.dist[4], 0.0);
  EXPECT_TRUE(std::isfinite(cam.max_r2));  // Finalize ran
  EXPECT_GT(cam.max_r2, 0.25);
}

TEST(CameraYamlTest, NameArgumentOverridesAndDefaults) {
  EXPECT_EQ(ParseCameraYaml(kRos, "cam.yaml", "left").name, "left");
  EXPECT_EQ(ParseCameraYaml(Edit("camera_name: center_camera\n", ""), "cam.yaml", "").name,
            "camera");
}

TEST(CameraYamlTest, ModelsAndAliases) {
  const std::string five = Edit("  cols: 4\n  data: [-0.1192, 0.162, 0.00073985, 0.0014]",
                                "  cols: 5\n  data: [-0.1, 0.05, 0.001, 0.002, -0.01]");
  EXPECT_EQ(ParseCameraYaml(five, "c", "").dist[4], -0.01);

  const Camera radtan = ParseCameraYaml(Edit("plumb_bob", "radtan"), "c", "");
  EXPECT_EQ(radtan.model, DistortionModel::kPlumbBob);

  for (const char* alias : {"equidistant", "fisheye", "kannala_brandt"}) {
    const Camera fe = ParseCameraYaml(Edit("plumb_bob", alias), "c", "");
    EXPECT_EQ(fe.model, DistortionModel::kEquidistant) << alias;
    EXPECT_EQ(fe.dist[1], 0.162);
  }

  const std::string rational8 = Edit(
      "distortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 4\n"
      "  data: [-0.1192, 0.162, 0.00073985, 0.0014]",
      "distortion_model: rational_polynomial\ndistortion_coefficients:\n  rows: 1\n"
      "  cols: 8\n  data: [0.12, -0.02, 4e-4, -2e-4, 0.001, 0.38, -0.01, 0.004]");
  const Camera r8 = ParseCameraYaml(rational8, "c", "");
  EXPECT_EQ(r8.model, DistortionModel::kRationalPolynomial);
  EXPECT_EQ(r8.dist[7], 0.004);

  // 5 coefficients for rational_polynomial are zero-padded (k4..k6 = 0).
  const Camera r5 = ParseCameraYaml(
      Edit("distortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 4\n"
           "  data: [-0.1192, 0.162, 0.00073985, 0.0014]",
           "distortion_model: rational_polynomial\ndistortion_coefficients:\n"
           "  data: [-0.1, 0.05, 0.001, 0.002, -0.01]"),
      "c", "");
  EXPECT_EQ(r5.dist[4], -0.01);
  EXPECT_EQ(r5.dist[5], 0.0);
  EXPECT_EQ(r5.dist[7], 0.0);
}

TEST(CameraYamlTest, RowsAndColsAreOptional) {
  const std::string text = Edit("  rows: 1\n  cols: 4\n  data: [-0.1192", "  data: [-0.1192");
  EXPECT_EQ(ParseCameraYaml(text, "c", "").dist[0], -0.1192);
  const std::string bare_k = Edit("  rows: 3\n  cols: 3\n  data: [2152.8", "  data: [2152.8");
  EXPECT_EQ(ParseCameraYaml(bare_k, "c", "").fx, 2152.8);
}

TEST(CameraYamlTest, ErrorsNameFileLineAndField) {
  ExpectError([] { ParseCameraYaml(Edit("image_width: 1920\n", ""), "cam.yaml", ""); },
              {"cam.yaml:1", "'image_width' is missing"});
  ExpectError(
      [] { ParseCameraYaml(Edit("image_height: 1200", "image_height: tall"), "cam.yaml", ""); },
      {"cam.yaml:2", "'image_height'", "'tall'"});
  ExpectError([] { ParseCameraYaml(Edit("image_width: 1920", "image_width: -5"), "cam.yaml", ""); },
              {"cam.yaml:1", "'image_width'"});
  ExpectError(
      [] { ParseCameraYaml(Edit("image_width: 1920", "image_width: 19.5"), "cam.yaml", ""); },
      {"cam.yaml:1", "'image_width'", "integer"});
  ExpectError(
      [] {
        ParseCameraYaml(
            Edit("  cols: 3\n  data: [2152.8, 0.0, 971.3, 0.0, 2155.5, 605.9, 0.0, 0.0, 1.0]",
                 "  cols: 3\n  data: [2152.8, 0.0, 971.3, 0.0, 2155.5, 605.9, 0.0]"),
            "cam.yaml", "");
      },
      {"cam.yaml:7", "field 'camera_matrix.data': expected 9 numbers, got 7"});
  ExpectError(
      [] {
        ParseCameraYaml(Edit("  data: [2152.8, 0.0, 971.3, 0.0, 2155.5, 605.9, 0.0, 0.0, 1.0]",
                             "  data: [2152.8, 0.0, 971.3, 0.0, 2155.5, 605.9, 0.0]"),
                        "cam.yaml", "");
      },
      {"cam.yaml:7", "'camera_matrix.data'"});
  ExpectError(
      [] {
        const std::string t = Edit(
            "camera_matrix:\n  rows: 3\n  cols: 3\n  data: [2152.8, 0.0, 971.3, 0.0, 2155.5, "
            "605.9, 0.0, 0.0, 1.0]",
            "camera_matrix:\n  data: [2152.8, 0.0, 971.3, 0.0, 2155.5, 605.9, 0.0]");
        ParseCameraYaml(t, "cam.yaml", "");
      },
      {"cam.yaml:5", "field 'camera_matrix.data': expected 9 numbers, got 7"});
  ExpectError(
      [] {
        ParseCameraYaml(
            Edit("  rows: 3\n  cols: 3\n  data: [2152.8", "  rows: 2\n  cols: 3\n  data: [2152.8"),
            "cam.yaml", "");
      },
      {"cam.yaml:5", "'camera_matrix.rows'", "expected 3", "got 2"});
  ExpectError(
      [] {
        ParseCameraYaml(Edit("  cols: 4\n  data: [-0.1192", "  cols: 5\n  data: [-0.1192"),
                        "cam.yaml", "");
      },
      {"cam.yaml:12", "'distortion_coefficients.data'", "1 x 5", "4 numbers"});
  ExpectError([] { ParseCameraYaml(Edit("0.0, 2155.5", "zero, 2155.5"), "cam.yaml", ""); },
              {"cam.yaml:7", "'camera_matrix.data[3]'", "'zero'"});
  ExpectError([] { ParseCameraYaml(Edit("0.162", ".nan"), "cam.yaml", ""); },
              {"cam.yaml:12", "'distortion_coefficients.data[1]'", "not finite"});
  ExpectError([] { ParseCameraYaml(Edit("0.162", "[1]"), "cam.yaml", ""); },
              {"cam.yaml:12", "'distortion_coefficients.data[1]'", "expected a number"});
  ExpectError([] { ParseCameraYaml(Edit("plumb_bob", "pinhole_radial"), "cam.yaml", ""); },
              {"cam.yaml:8", "'distortion_model'", "unknown model 'pinhole_radial'"});
  ExpectError([] { ParseCameraYaml(Edit("distortion_model: plumb_bob\n", ""), "cam.yaml", ""); },
              {"cam.yaml:1", "'distortion_model' is missing"});
  ExpectError(
      [] {
        ParseCameraYaml(Edit("distortion_coefficients:\n  rows: 1\n  cols: 4\n  data: [-0.1192, "
                             "0.162, 0.00073985, 0.0014]\n",
                             ""),
                        "cam.yaml", "");
      },
      {"cam.yaml:", "'distortion_coefficients' is missing"});
  ExpectError(
      [] {
        ParseCameraYaml(Edit("  cols: 4\n  data: [-0.1192, 0.162, 0.00073985, 0.0014]",
                             "  cols: 3\n  data: [-0.1192, 0.162, 0.00073985]"),
                        "cam.yaml", "");
      },
      {"cam.yaml:12", "'plumb_bob' expects 4 or 5 numbers, got 3"});
  ExpectError(
      [] {
        ParseCameraYaml(Edit("plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 4\n  data: "
                             "[-0.1192, 0.162, 0.00073985, 0.0014]",
                             "equidistant\ndistortion_coefficients:\n  data: [-0.1192, 0.162, "
                             "0.00073985, 0.0014, 0.1]"),
                        "cam.yaml", "");
      },
      {"cam.yaml:10", "'equidistant' expects 4 numbers, got 5"});
  ExpectError(
      [] { ParseCameraYaml(Edit("2152.8, 0.0, 971.3", "2152.8, 3.0, 971.3"), "cam.yaml", ""); },
      {"cam.yaml:7", "skew"});
  ExpectError([] { ParseCameraYaml(Edit("0.0, 0.0, 1.0]", "0.0, 0.0, 2.0]"), "cam.yaml", ""); },
              {"cam.yaml:7", "'camera_matrix.data'"});
  ExpectError(
      [] { ParseCameraYaml(Edit("2152.8, 0.0, 971.3", "-2152.8, 0.0, 971.3"), "cam.yaml", ""); },
      {"cam.yaml:7", "focal"});
  ExpectError(
      [] {
        ParseCameraYaml(Edit("data: [1.0, 0.0, 0.0, 0.0, 1.0", "data: [1.0, 0.0, 0.0, 0.0, 1.0]]"),
                        "cam.yaml", "");
      },
      {"cam.yaml:16", "YAML syntax error"});
  ExpectError(
      [] {
        ParseCameraYaml(Edit("distortion_model: plumb_bob", "distortion_model:"), "cam.yaml", "");
      },
      {"cam.yaml:8", "'distortion_model' is empty"});
  ExpectError([] { ParseCameraYaml("- a\n- b\n", "cam.yaml", ""); }, {"cam.yaml:1", "camera_info"});
  ExpectError([] { ParseCameraYaml("", "cam.yaml", ""); }, {"cam.yaml", "camera_info"});
  ExpectError([] { ReadCameraYaml("/nonexistent/cam.yaml", ""); }, {"/nonexistent/cam.yaml"});
}

TEST(CameraYamlTest, SyntaxErrorsCarryTheOneBasedLine) {
  // Unterminated flow sequence opened on line 7.
  try {
    ParseCameraYaml(Edit("0.0, 0.0, 1.0]\n", "0.0, 0.0, 1.0\n"), "cam.yaml", "");
    FAIL() << "no error";
  } catch (const Error& e) {
    std::smatch m;
    const std::string what = e.what();
    ASSERT_TRUE(std::regex_search(what, m, std::regex("cam\\.yaml:([0-9]+): YAML syntax error")))
        << what;
    EXPECT_GE(std::stoi(m[1]), 7) << what;
  }
  // A tab in the indentation on line 3.
  ExpectError([] { ParseCameraYaml("a: 1\nb:\n\t- 2\n", "cam.yaml", ""); }, {"cam.yaml:3:"});
}

TEST(CameraYamlTest, CameraToYamlRoundTripsExactly) {
  for (DistortionModel model : {DistortionModel::kPlumbBob, DistortionModel::kRationalPolynomial,
                                DistortionModel::kEquidistant}) {
    Camera cam;
    cam.name = "synthetic cam: #1";  // needs quoting
    cam.width = 1024;
    cam.height = 768;
    cam.fx = 800.0 / 3.0;
    cam.fy = 801.123456789012345;
    cam.cx = 511.5;
    cam.cy = 383.25;
    cam.model = model;
    cam.dist = {-0.01 / 3, 0.002, 1e-4 / 7, -2e-5, 0.001, 0.0, 0.0, 0.0};
    if (model == DistortionModel::kPlumbBob) cam.dist[4] = 1e-3 / 3;
    if (model == DistortionModel::kRationalPolynomial)
      cam.dist = {0.1, -0.01, 1e-4, 2e-5, 1e-3, 0.3, -0.01, 1e-3 / 7};
    if (model == DistortionModel::kEquidistant) cam.dist[4] = 0;
    cam.Finalize();
    const std::string text = CameraToYaml(cam);
    const Camera back = ParseCameraYaml(text, "generated", "");
    EXPECT_EQ(back.name, cam.name) << text;
    EXPECT_EQ(back.width, cam.width);
    EXPECT_EQ(back.height, cam.height);
    EXPECT_EQ(back.fx, cam.fx) << text;
    EXPECT_EQ(back.fy, cam.fy);
    EXPECT_EQ(back.cx, cam.cx);
    EXPECT_EQ(back.cy, cam.cy);
    EXPECT_EQ(back.model, cam.model);
    for (int i = 0; i < 8; ++i) EXPECT_EQ(back.dist[i], cam.dist[i]) << i << "\n" << text;
    EXPECT_EQ(back.max_r2, cam.max_r2);
    EXPECT_NE(text.find(std::string("distortion_model: ") + DistortionModelName(model)),
              std::string::npos)
        << text;
  }
}

TEST(CameraYamlTest, CameraToYamlLooksLikeRos) {
  const Camera cam = ParseCameraYaml(kRos, "cam.yaml", "");
  const std::string text = CameraToYaml(cam);
  EXPECT_NE(text.find("image_width: 1920"), std::string::npos) << text;
  EXPECT_NE(text.find("data: [2152.8, 0.0, 971.3, 0.0, 2155.5, 605.9, 0.0, 0.0, 1.0]"),
            std::string::npos)
      << text;
  EXPECT_NE(text.find("rows: 3"), std::string::npos);
}

fs::path OpencalibDir() {
  for (const fs::path& dir :
       {fs::path(LIMNER_TEST_DATA_DIR) / "opencalib", fs::path("/work/shared/data/opencalib")})
    if (fs::exists(dir / "ours1" / "camera.yaml")) return dir;
  return {};
}

TEST(CameraYamlTest, ParsesTheRealOpenCalibFiles) {
  const fs::path dir = OpencalibDir();
  if (dir.empty()) GTEST_SKIP() << "opencalib data not found";
  int parsed = 0;
  for (const auto& entry : fs::directory_iterator(dir)) {
    const fs::path path = entry.path() / "camera.yaml";
    if (!fs::exists(path)) continue;
    const Camera cam = ReadCameraYaml(path.string(), "");
    EXPECT_EQ(cam.width, 1920) << path;
    EXPECT_EQ(cam.height, 1200) << path;
    EXPECT_EQ(cam.model, DistortionModel::kPlumbBob) << path;
    EXPECT_GT(cam.fx, 2000) << path;
    EXPECT_GT(cam.max_r2, 0.25) << path;
    ++parsed;
  }
  EXPECT_GE(parsed, 1);
  const Camera ours3 = ReadCameraYaml((dir / "ours3" / "camera.yaml").string(), "x");
  EXPECT_EQ(ours3.name, "x");
  EXPECT_EQ(ours3.dist[4], 0.429959);  // the 5-coefficient file
  EXPECT_EQ(ours3.fx, 2117.31);
}

}  // namespace
}  // namespace limner
