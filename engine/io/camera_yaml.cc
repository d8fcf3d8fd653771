// ROS camera_info YAML reader/writer. Every error names the source, the
// 1-based YAML line and the field, e.g.
//   cam.yaml:7: field 'camera_matrix.data': expected 9 numbers, got 7
#include "engine/io/camera_yaml.h"

#include <yaml-cpp/yaml.h>

#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <vector>

#include "engine/core/check.h"

namespace limner {
namespace {

// Where to point the user: the node's own line when it exists, else the
// closest existing ancestor's (a missing key points at its parent map).
struct Context {
  const std::string& source;
};

std::string Where(const Context& ctx, const YAML::Node& node, const YAML::Node& fallback) {
  std::ostringstream out;
  out << ctx.source;
  YAML::Mark mark = YAML::Mark::null_mark();
  if (node.IsDefined()) mark = node.Mark();
  if (mark.is_null() && fallback.IsDefined()) mark = fallback.Mark();
  if (!mark.is_null()) out << ":" << mark.line + 1;
  return out.str();
}

std::string Describe(const YAML::Node& node) {
  if (!node.IsDefined() || node.IsNull()) return "nothing";
  if (node.IsScalar()) return "'" + node.Scalar() + "'";
  if (node.IsSequence()) return "a list";
  return "a map";
}

YAML::Node Require(const Context& ctx, const YAML::Node& parent, const std::string& parent_name,
                   const std::string& key) {
  const YAML::Node node = parent[key];
  if (!node.IsDefined() || node.IsNull()) {
    const std::string field = parent_name.empty() ? key : parent_name + "." + key;
    if (node.IsDefined()) {  // present but empty: point at its key
      for (auto it = parent.begin(); it != parent.end(); ++it)
        if (it->first.IsScalar() && it->first.Scalar() == key)
          LIMNER_THROW(Where(ctx, it->first, parent) << ": field '" << field << "' is empty");
    }
    LIMNER_THROW(Where(ctx, YAML::Node(), parent) << ": field '" << field << "' is missing");
  }
  return node;
}

double ToDouble(const Context& ctx, const YAML::Node& node, const YAML::Node& parent,
                const std::string& field) {
  if (!node.IsScalar())
    LIMNER_THROW(Where(ctx, node, parent)
                 << ": field '" << field << "': expected a number, got " << Describe(node));
  double value = 0;
  try {
    value = node.as<double>();
  } catch (const YAML::Exception&) {
    LIMNER_THROW(Where(ctx, node, parent)
                 << ": field '" << field << "': expected a number, got " << Describe(node));
  }
  if (!std::isfinite(value))
    LIMNER_THROW(Where(ctx, node, parent)
                 << ": field '" << field << "': number is not finite (" << node.Scalar() << ")");
  return value;
}

int ToInt(const Context& ctx, const YAML::Node& node, const YAML::Node& parent,
          const std::string& field) {
  if (!node.IsScalar())
    LIMNER_THROW(Where(ctx, node, parent)
                 << ": field '" << field << "': expected an integer, got " << Describe(node));
  long long value = 0;
  try {
    value = node.as<long long>();
  } catch (const YAML::Exception&) {
    LIMNER_THROW(Where(ctx, node, parent)
                 << ": field '" << field << "': expected an integer, got " << Describe(node));
  }
  if (value < 0 || value > (1 << 20))
    LIMNER_THROW(Where(ctx, node, parent)
                 << ": field '" << field << "': " << value << " is out of range");
  return static_cast<int>(value);
}

// A ROS matrix {rows, cols, data}; rows/cols are optional but must agree with
// data when present. A bare list is accepted as the data.
std::vector<double> ReadMatrix(const Context& ctx, const YAML::Node& parent, const std::string& key,
                               int expected_rows, int expected_cols) {
  const YAML::Node node = Require(ctx, parent, "", key);
  // Never reassign a YAML::Node: operator= writes through to the node it
  // refers to. Copy-construct instead.
  const YAML::Node data = node.IsMap() ? Require(ctx, node, key, "data") : node;
  int rows = -1, cols = -1;
  if (node.IsMap()) {
    if (node["rows"].IsDefined()) rows = ToInt(ctx, node["rows"], node, key + ".rows");
    if (node["cols"].IsDefined()) cols = ToInt(ctx, node["cols"], node, key + ".cols");
  }
  const std::string field = node.IsMap() ? key + ".data" : key;
  if (!data.IsSequence())
    LIMNER_THROW(Where(ctx, data, node) << ": field '" << field
                                        << "': expected a list of numbers, got " << Describe(data));
  std::vector<double> values;
  for (size_t i = 0; i < data.size(); ++i)
    values.push_back(ToDouble(ctx, data[i], data, field + "[" + std::to_string(i) + "]"));
  const int n = static_cast<int>(values.size());
  if (expected_rows > 0 && rows >= 0 && rows != expected_rows)
    LIMNER_THROW(Where(ctx, node["rows"], node)
                 << ": field '" << key << ".rows': expected " << expected_rows << ", got " << rows);
  if (expected_cols > 0 && cols >= 0 && cols != expected_cols)
    LIMNER_THROW(Where(ctx, node["cols"], node)
                 << ": field '" << key << ".cols': expected " << expected_cols << ", got " << cols);
  if (expected_rows > 0 && expected_cols > 0 && n != expected_rows * expected_cols)
    LIMNER_THROW(Where(ctx, data, node) << ": field '" << field << "': expected "
                                        << expected_rows * expected_cols << " numbers, got " << n);
  if (rows >= 0 && cols >= 0 && rows * cols != n)
    LIMNER_THROW(Where(ctx, data, node) << ": field '" << field << "': rows x cols = " << rows
                                        << " x " << cols << " but data holds " << n << " numbers");
  if (rows >= 0 && cols < 0 && (rows == 0 || n % rows != 0))
    LIMNER_THROW(Where(ctx, data, node) << ": field '" << field << "': " << n
                                        << " numbers do not fill " << rows << " rows");
  if (cols >= 0 && rows < 0 && (cols == 0 || n % cols != 0))
    LIMNER_THROW(Where(ctx, data, node) << ": field '" << field << "': " << n
                                        << " numbers do not fill " << cols << " columns");
  return values;
}

bool ParseModel(const std::string& text, DistortionModel* model) {
  std::string s;
  for (char c : text) s += static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  if (s == "plumb_bob" || s == "radtan" || s == "radial-tangential") {
    *model = DistortionModel::kPlumbBob;
  } else if (s == "rational_polynomial") {
    *model = DistortionModel::kRationalPolynomial;
  } else if (s == "equidistant" || s == "fisheye" || s == "kannala_brandt") {
    *model = DistortionModel::kEquidistant;
  } else {
    return false;
  }
  return true;
}

Camera ParseRoot(const Context& ctx, const YAML::Node& root, const std::string& name) {
  if (!root.IsMap())
    LIMNER_THROW(Where(ctx, root, YAML::Node())
                 << ": expected a camera_info map (image_width, camera_matrix, ...), got "
                 << Describe(root));
  Camera cam;
  const YAML::Node name_node = root["camera_name"];
  if (!name.empty()) {
    cam.name = name;
  } else if (name_node.IsDefined() && name_node.IsScalar() && !name_node.Scalar().empty()) {
    cam.name = name_node.Scalar();
  } else {
    cam.name = "camera";
  }

  const YAML::Node w = Require(ctx, root, "", "image_width");
  const YAML::Node h = Require(ctx, root, "", "image_height");
  cam.width = ToInt(ctx, w, root, "image_width");
  cam.height = ToInt(ctx, h, root, "image_height");
  if (cam.width <= 0) LIMNER_THROW(Where(ctx, w, root) << ": field 'image_width' must be positive");
  if (cam.height <= 0)
    LIMNER_THROW(Where(ctx, h, root) << ": field 'image_height' must be positive");

  const std::vector<double> k = ReadMatrix(ctx, root, "camera_matrix", 3, 3);
  const YAML::Node k_node = root["camera_matrix"];
  const YAML::Node k_data = k_node.IsMap() ? k_node["data"] : k_node;
  cam.fx = k[0];
  cam.cx = k[2];
  cam.fy = k[4];
  cam.cy = k[5];
  if (!(cam.fx > 0) || !(cam.fy > 0))
    LIMNER_THROW(Where(ctx, k_data, root) << ": field 'camera_matrix.data': focal lengths fx="
                                          << cam.fx << ", fy=" << cam.fy << " must be positive");
  if (std::abs(k[1]) > 1e-6 * cam.fx)
    LIMNER_THROW(Where(ctx, k_data, root) << ": field 'camera_matrix.data': skew " << k[1]
                                          << " is not supported (must be 0)");
  if (k[3] != 0 || k[6] != 0 || k[7] != 0 || k[8] != 1)
    LIMNER_THROW(Where(ctx, k_data, root)
                 << ": field 'camera_matrix.data': not a camera matrix (row 3 must be 0 0 1 and "
                 << "element 4 must be 0)");

  const YAML::Node model_node = Require(ctx, root, "", "distortion_model");
  if (!model_node.IsScalar() || !ParseModel(model_node.Scalar(), &cam.model))
    LIMNER_THROW(Where(ctx, model_node, root)
                 << ": field 'distortion_model': unknown model " << Describe(model_node)
                 << " (expected plumb_bob or radtan, rational_polynomial, or equidistant, fisheye "
                    "or kannala_brandt)");

  const std::vector<double> d = ReadMatrix(ctx, root, "distortion_coefficients", 0, 0);
  const YAML::Node d_node = root["distortion_coefficients"];
  const YAML::Node d_data = d_node.IsMap() ? d_node["data"] : d_node;
  const size_t n = d.size();
  bool ok = false;
  const char* expected = "";
  switch (cam.model) {
    case DistortionModel::kPlumbBob:
      ok = n == 4 || n == 5;
      expected = "4 or 5";
      break;
    case DistortionModel::kRationalPolynomial:
      ok = n >= 5 && n <= 8;
      expected = "8 (or 5 to 8)";
      break;
    case DistortionModel::kEquidistant:
      ok = n == 4;
      expected = "4";
      break;
  }
  if (!ok)
    LIMNER_THROW(Where(ctx, d_data, root)
                 << ": field 'distortion_coefficients.data': distortion_model '"
                 << model_node.Scalar() << "'"
                 << (model_node.Scalar() != DistortionModelName(cam.model)
                         ? std::string(" (") + DistortionModelName(cam.model) + ")"
                         : std::string())
                 << " expects " << expected << " numbers, got " << n);
  cam.dist.fill(0.0);
  for (size_t i = 0; i < n; ++i) cam.dist[i] = d[i];

  try {
    cam.Finalize();
  } catch (const Error& e) {
    LIMNER_THROW(ctx.source << ": " << e.what());
  }
  return cam;
}

// Shortest decimal that reads back to the same double.
std::string FormatNumber(double v) {
  char buf[64];
  for (int precision = 15; precision <= 17; ++precision) {
    std::snprintf(buf, sizeof(buf), "%.*g", precision, v);
    if (std::strtod(buf, nullptr) == v) break;
  }
  std::string s = buf;
  // Keep it a float in YAML's eyes (1 -> 1.0) unless it uses an exponent.
  if (s.find_first_of(".eEn") == std::string::npos) s += ".0";
  return s;
}

void EmitMatrix(YAML::Emitter& out, const std::string& key, int rows, int cols,
                const std::vector<double>& data) {
  out << YAML::Key << key << YAML::Value << YAML::BeginMap;
  out << YAML::Key << "rows" << YAML::Value << rows;
  out << YAML::Key << "cols" << YAML::Value << cols;
  out << YAML::Key << "data" << YAML::Value << YAML::Flow << YAML::BeginSeq;
  for (double v : data) out << FormatNumber(v);
  out << YAML::EndSeq << YAML::EndMap;
}

}  // namespace

Camera ParseCameraYaml(const std::string& text, const std::string& source_name,
                       const std::string& name) {
  const Context ctx{source_name};
  YAML::Node root;
  try {
    root = YAML::Load(text);
  } catch (const YAML::ParserException& e) {
    LIMNER_THROW(
        source_name << (e.mark.is_null() ? std::string() : ":" + std::to_string(e.mark.line + 1))
                    << ": YAML syntax error: " << e.msg);
  } catch (const YAML::Exception& e) {
    LIMNER_THROW(source_name << ": cannot parse YAML: " << e.what());
  }
  try {
    return ParseRoot(ctx, root, name);
  } catch (const YAML::Exception& e) {
    // Anything the explicit checks above missed still names the file.
    LIMNER_THROW(
        source_name << (e.mark.is_null() ? std::string() : ":" + std::to_string(e.mark.line + 1))
                    << ": invalid camera_info: " << e.msg);
  }
}

Camera ReadCameraYaml(const std::string& path, const std::string& name) {
  std::ifstream in(path, std::ios::binary);
  if (!in) LIMNER_THROW(path << ": cannot open camera file");
  std::ostringstream text;
  text << in.rdbuf();
  if (in.bad()) LIMNER_THROW(path << ": read error");
  return ParseCameraYaml(text.str(), path, name);
}

std::string CameraToYaml(const Camera& camera) {
  YAML::Emitter out;
  out << YAML::BeginMap;
  out << YAML::Key << "image_width" << YAML::Value << camera.width;
  out << YAML::Key << "image_height" << YAML::Value << camera.height;
  out << YAML::Key << "camera_name" << YAML::Value
      << (camera.name.empty() ? std::string("camera") : camera.name);
  EmitMatrix(out, "camera_matrix", 3, 3,
             {camera.fx, 0.0, camera.cx, 0.0, camera.fy, camera.cy, 0.0, 0.0, 1.0});
  out << YAML::Key << "distortion_model" << YAML::Value << DistortionModelName(camera.model);
  size_t n = 5;
  if (camera.model == DistortionModel::kRationalPolynomial) n = 8;
  if (camera.model == DistortionModel::kEquidistant) n = 4;
  EmitMatrix(out, "distortion_coefficients", 1, static_cast<int>(n),
             std::vector<double>(camera.dist.begin(), camera.dist.begin() + n));
  EmitMatrix(out, "rectification_matrix", 3, 3, {1, 0, 0, 0, 1, 0, 0, 0, 1});
  EmitMatrix(out, "projection_matrix", 3, 4,
             {camera.fx, 0.0, camera.cx, 0.0, 0.0, camera.fy, camera.cy, 0.0, 0.0, 0.0, 1.0, 0.0});
  out << YAML::EndMap;
  return std::string(out.c_str()) + "\n";
}

}  // namespace limner
