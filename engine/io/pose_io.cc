#include "engine/io/pose_io.h"

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <map>
#include <sstream>

#include "engine/core/check.h"

namespace limner {
namespace {

struct TextLine {
  int number = 0;  // 1-based
  std::vector<std::string> fields;
};

// Splits into whitespace-separated fields; '#' starts a comment; blank lines,
// a UTF-8 BOM and CRLF line ends are tolerated.
std::vector<TextLine> SplitLines(const std::string& text) {
  std::vector<TextLine> lines;
  size_t pos = 0;
  if (text.compare(0, 3, "\xEF\xBB\xBF") == 0) pos = 3;
  int number = 0;
  while (pos <= text.size()) {
    size_t end = text.find('\n', pos);
    if (end == std::string::npos) end = text.size();
    ++number;
    std::string line = text.substr(pos, end - pos);
    const size_t hash = line.find('#');
    if (hash != std::string::npos) line.resize(hash);
    TextLine parsed;
    parsed.number = number;
    size_t i = 0;
    while (i < line.size()) {
      while (i < line.size() && std::isspace(static_cast<unsigned char>(line[i]))) ++i;
      size_t j = i;
      while (j < line.size() && !std::isspace(static_cast<unsigned char>(line[j]))) ++j;
      if (j > i) parsed.fields.push_back(line.substr(i, j - i));
      i = j;
    }
    if (!parsed.fields.empty()) lines.push_back(std::move(parsed));
    if (end == text.size()) break;
    pos = end + 1;
  }
  return lines;
}

std::string Where(const std::string& source, int line) {
  return source + ":" + std::to_string(line);
}

// Locale-independent full-token number parse.
bool ParseDouble(const std::string& token, double* value) {
  const char* begin = token.data();
  const char* end = token.data() + token.size();
  if (begin != end && *begin == '+') ++begin;
  if (begin == end) return false;
  const auto result = std::from_chars(begin, end, *value);
  return result.ec == std::errc() && result.ptr == end;
}

double Number(const std::string& source, int line, const char* field, const std::string& token) {
  double value = 0;
  if (!ParseDouble(token, &value))
    LIMNER_THROW(Where(source, line)
                 << ": field '" << field << "': expected a number, got '" << token << "'");
  if (!std::isfinite(value))
    LIMNER_THROW(Where(source, line)
                 << ": field '" << field << "': number is not finite ('" << token << "')");
  return value;
}

// Reads tx ty tz qx qy qz qw starting at fields[first].
Rigid3d PoseFields(const std::string& source, const TextLine& line, size_t first) {
  static const char* kNames[7] = {"tx", "ty", "tz", "qx", "qy", "qz", "qw"};
  double v[7];
  for (int i = 0; i < 7; ++i) v[i] = Number(source, line.number, kNames[i], line.fields[first + i]);
  const Eigen::Quaterniond q(v[6], v[3], v[4], v[5]);
  const double norm = q.norm();
  if (!(norm > 1e-6))
    LIMNER_THROW(Where(source, line.number)
                 << ": fields 'qx qy qz qw': quaternion has (near) zero norm " << norm);
  return Rigid3d(q.normalized(), Eigen::Vector3d(v[0], v[1], v[2]));
}

void CheckImageName(const std::string& source, int line, const std::string& name) {
  if (name == "." || name == ".." || name.find('/') != std::string::npos ||
      name.find('\\') != std::string::npos)
    LIMNER_THROW(Where(source, line) << ": field 'filename': '" << name
                                     << "' must be a plain file name inside images/ (no '/', "
                                     << "'\\' or '..')");
}

void CheckDuplicate(const std::string& source, int line, const std::string& name,
                    std::map<std::string, int>* seen) {
  const auto [it, inserted] = seen->emplace(name, line);
  if (!inserted)
    LIMNER_THROW(Where(source, line) << ": duplicate image '" << name << "' (first listed on line "
                                     << it->second << ")");
}

std::string ReadText(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) LIMNER_THROW(path << ": cannot open file");
  std::ostringstream text;
  text << in.rdbuf();
  if (in.bad()) LIMNER_THROW(path << ": read error");
  return text.str();
}

std::string YamlWhere(const std::string& source, const YAML::Node& node,
                      const YAML::Node& fallback) {
  YAML::Mark mark = node.IsDefined() ? node.Mark() : YAML::Mark::null_mark();
  if (mark.is_null() && fallback.IsDefined()) mark = fallback.Mark();
  if (mark.is_null()) return source;
  return source + ":" + std::to_string(mark.line + 1);
}

double YamlNumber(const std::string& source, const YAML::Node& node, const YAML::Node& parent,
                  const std::string& field) {
  double value = 0;
  bool ok = node.IsScalar();
  if (ok) {
    try {
      value = node.as<double>();
    } catch (const YAML::Exception&) {
      ok = false;
    }
  }
  if (!ok)
    LIMNER_THROW(YamlWhere(source, node, parent)
                 << ": field '" << field << "': expected a number, got "
                 << (node.IsScalar() ? "'" + node.Scalar() + "'" : std::string("a non-scalar")));
  if (!std::isfinite(value))
    LIMNER_THROW(YamlWhere(source, node, parent)
                 << ": field '" << field << "': number is not finite (" << node.Scalar() << ")");
  return value;
}

// 16 numbers from a flat list, a list of 4 rows, or {rows, cols, data}.
Eigen::Matrix4d YamlMatrix4(const std::string& source, const YAML::Node& node,
                            const YAML::Node& parent, const std::string& key) {
  std::vector<double> values;
  // Never reassign a YAML::Node: operator= writes through to the node it
  // refers to. Copy-construct instead.
  const YAML::Node data = node.IsMap() ? node["data"] : node;
  const std::string field = node.IsMap() ? key + ".data" : key;
  if (node.IsMap()) {
    if (!data.IsDefined())
      LIMNER_THROW(YamlWhere(source, node, parent) << ": field '" << field << "' is missing");
    for (const char* dim : {"rows", "cols"}) {
      const YAML::Node d = node[dim];
      if (d.IsDefined() && YamlNumber(source, d, node, key + "." + dim) != 4)
        LIMNER_THROW(YamlWhere(source, d, node)
                     << ": field '" << key << "." << dim << "': expected 4, got " << d.Scalar());
    }
  }
  if (!data.IsSequence())
    LIMNER_THROW(YamlWhere(source, data, parent)
                 << ": field '" << field << "': expected a list of 16 numbers (row-major)");
  if (data.size() == 4 && data[0].IsSequence()) {
    for (size_t r = 0; r < 4; ++r) {
      const YAML::Node row = data[r];
      if (!row.IsSequence() || row.size() != 4)
        LIMNER_THROW(YamlWhere(source, row, data)
                     << ": field '" << field << "[" << r << "]': expected a row of 4 numbers");
      for (size_t c = 0; c < 4; ++c)
        values.push_back(YamlNumber(
            source, row[c], row, field + "[" + std::to_string(r) + "][" + std::to_string(c) + "]"));
    }
  } else {
    for (size_t i = 0; i < data.size(); ++i)
      values.push_back(YamlNumber(source, data[i], data, field + "[" + std::to_string(i) + "]"));
    if (values.size() != 16)
      LIMNER_THROW(YamlWhere(source, data, parent)
                   << ": field '" << field << "': expected 16 numbers (row-major 4x4), got "
                   << values.size());
  }
  Eigen::Matrix4d m;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) m(r, c) = values[r * 4 + c];
  const std::string where = YamlWhere(source, data, parent);
  if ((m.row(3) - Eigen::RowVector4d(0, 0, 0, 1)).cwiseAbs().maxCoeff() > 1e-6)
    LIMNER_THROW(where << ": field '" << field << "': last row must be 0 0 0 1");
  const Eigen::Matrix3d R = m.topLeftCorner<3, 3>();
  const double ortho = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  if (ortho > 1e-2 || R.determinant() <= 0)
    LIMNER_THROW(where << ": field '" << field
                       << "': the 3x3 block is not a rotation (|R^T R - I| = " << ortho
                       << ", det = " << R.determinant() << ")");
  return m;
}

}  // namespace

std::vector<NamedPose> ParseImagePoses(const std::string& text, const std::string& source) {
  std::vector<NamedPose> poses;
  std::map<std::string, int> seen;
  for (const TextLine& line : SplitLines(text)) {
    if (line.fields.size() != 8)
      LIMNER_THROW(Where(source, line.number) << ": expected 8 fields (filename tx ty tz qx qy qz "
                                              << "qw), got " << line.fields.size());
    NamedPose pose;
    pose.name = line.fields[0];
    CheckImageName(source, line.number, pose.name);
    CheckDuplicate(source, line.number, pose.name, &seen);
    pose.pose = PoseFields(source, line, 1);
    poses.push_back(std::move(pose));
  }
  return poses;
}

std::vector<NamedPose> ReadImagePoses(const std::string& path) {
  return ParseImagePoses(ReadText(path), path);
}

std::vector<StampedPose> ParseTrajectory(const std::string& text, const std::string& source) {
  std::vector<StampedPose> poses;
  int previous_line = 0;
  for (const TextLine& line : SplitLines(text)) {
    if (line.fields.size() != 8)
      LIMNER_THROW(Where(source, line.number) << ": expected 8 fields (timestamp tx ty tz qx qy qz "
                                              << "qw), got " << line.fields.size());
    StampedPose pose;
    pose.timestamp = Number(source, line.number, "timestamp", line.fields[0]);
    if (!poses.empty() && !(pose.timestamp > poses.back().timestamp)) {
      char buf[160];
      std::snprintf(buf, sizeof(buf), "timestamp %.9f is not greater than %.9f on line %d",
                    pose.timestamp, poses.back().timestamp, previous_line);
      LIMNER_THROW(Where(source, line.number)
                   << ": field 'timestamp': " << buf << " (timestamps must increase strictly)");
    }
    pose.pose = PoseFields(source, line, 1);
    poses.push_back(pose);
    previous_line = line.number;
  }
  return poses;
}

std::vector<StampedPose> ReadTrajectory(const std::string& path) {
  return ParseTrajectory(ReadText(path), path);
}

std::vector<ImageStamp> ParseImageStamps(const std::string& text, const std::string& source) {
  std::vector<ImageStamp> stamps;
  std::map<std::string, int> seen;
  for (const TextLine& line : SplitLines(text)) {
    if (line.fields.size() != 2 && line.fields.size() != 3)
      LIMNER_THROW(Where(source, line.number) << ": expected 2 or 3 fields (timestamp filename "
                                              << "[camera]), got " << line.fields.size());
    ImageStamp stamp;
    stamp.timestamp = Number(source, line.number, "timestamp", line.fields[0]);
    stamp.name = line.fields[1];
    CheckImageName(source, line.number, stamp.name);
    CheckDuplicate(source, line.number, stamp.name, &seen);
    if (line.fields.size() == 3) stamp.camera = line.fields[2];
    stamps.push_back(std::move(stamp));
  }
  return stamps;
}

std::vector<ImageStamp> ReadImageStamps(const std::string& path) {
  return ParseImageStamps(ReadText(path), path);
}

Rigid3d ParseExtrinsicYaml(const std::string& text, const std::string& source) {
  YAML::Node root;
  try {
    root = YAML::Load(text);
  } catch (const YAML::ParserException& e) {
    LIMNER_THROW(
        source << (e.mark.is_null() ? std::string() : ":" + std::to_string(e.mark.line + 1))
               << ": YAML syntax error: " << e.msg);
  } catch (const YAML::Exception& e) {
    LIMNER_THROW(source << ": cannot parse YAML: " << e.what());
  }
  try {
    if (!root.IsMap())
      LIMNER_THROW(YamlWhere(source, root, YAML::Node())
                   << ": expected a map with the key 'T_sensor_camera'");
    const YAML::Node forward = root["T_sensor_camera"];
    // The inverse is accepted under its own name: the classic mix-up
    // between T_sensor_camera and T_camera_sensor is then explicit.
    const YAML::Node inverse = root["T_camera_sensor"];
    if (forward.IsDefined() && inverse.IsDefined())
      LIMNER_THROW(YamlWhere(source, inverse, root)
                   << ": give either 'T_sensor_camera' or 'T_camera_sensor', not both");
    if (forward.IsDefined())
      return Rigid3d::FromMatrix(YamlMatrix4(source, forward, root, "T_sensor_camera"));
    if (inverse.IsDefined())
      return Rigid3d::FromMatrix(YamlMatrix4(source, inverse, root, "T_camera_sensor")).Inverse();
    LIMNER_THROW(YamlWhere(source, YAML::Node(), root)
                 << ": field 'T_sensor_camera' is missing (16 numbers, row-major)");
  } catch (const YAML::Exception& e) {
    LIMNER_THROW(
        source << (e.mark.is_null() ? std::string() : ":" + std::to_string(e.mark.line + 1))
               << ": invalid extrinsic: " << e.msg);
  }
}

Rigid3d ReadExtrinsicYaml(const std::string& path) {
  return ParseExtrinsicYaml(ReadText(path), path);
}

Rigid3d InterpolateTrajectory(const std::vector<StampedPose>& trajectory, double t,
                              double max_extrapolation_s) {
  if (trajectory.empty()) LIMNER_THROW("cannot interpolate an empty trajectory");
  if (!std::isfinite(t)) LIMNER_THROW("cannot interpolate the trajectory at a non-finite time");
  const double t0 = trajectory.front().timestamp;
  const double tn = trajectory.back().timestamp;
  const double margin = std::max(0.0, max_extrapolation_s);
  if (t < t0 - margin || t > tn + margin) {
    char buf[256];
    std::snprintf(buf, sizeof(buf),
                  "time %.9f lies outside the trajectory [%.9f, %.9f] by %.6f s (allowed %.6f s)",
                  t, t0, tn, t < t0 ? t0 - t : t - tn, margin);
    LIMNER_THROW(buf);
  }
  if (t == t0) return trajectory.front().pose;
  if (t == tn) return trajectory.back().pose;
  if (trajectory.size() == 1) return trajectory.front().pose;
  size_t b;
  if (t < t0) {
    b = 1;
  } else if (t > tn) {
    b = trajectory.size() - 1;
  } else {
    const auto it =
        std::upper_bound(trajectory.begin(), trajectory.end(), t,
                         [](double value, const StampedPose& p) { return value < p.timestamp; });
    b = static_cast<size_t>(it - trajectory.begin());
  }
  const StampedPose& pa = trajectory[b - 1];
  const StampedPose& pb = trajectory[b];
  if (t == pa.timestamp) return pa.pose;
  const double s = (t - pa.timestamp) / (pb.timestamp - pa.timestamp);
  if (s >= 0 && s <= 1) return InterpolateSE3(pa.pose, pb.pose, s);
  // Extrapolation at constant body velocity along the end segment.
  return pa.pose * ExpSE3(s * LogSE3(pa.pose.Inverse() * pb.pose));
}

std::string FormatImagePoses(const std::vector<NamedPose>& poses) {
  std::string out;
  for (const NamedPose& p : poses) {
    if (p.name.empty() || std::any_of(p.name.begin(), p.name.end(), [](char c) {
          return std::isspace(static_cast<unsigned char>(c)) || c == '#';
        }))
      LIMNER_THROW("image name '" << p.name
                                  << "' cannot be written to image_poses.txt (empty, whitespace "
                                  << "or '#')");
    const Eigen::Quaterniond q = p.pose.rotation.normalized();
    const Eigen::Vector3d& t = p.pose.translation;
    out += p.name;
    const double values[7] = {t.x(), t.y(), t.z(), q.x(), q.y(), q.z(), q.w()};
    for (int i = 0; i < 7; ++i) {
      if (!std::isfinite(values[i]))
        LIMNER_THROW("image '" << p.name << "': pose holds a non-finite number");
      const int precision = i < 3 ? 9 : 12;
      const int n = std::snprintf(nullptr, 0, " %.*f", precision, values[i]);
      std::string field(static_cast<size_t>(n) + 1, '\0');
      std::snprintf(field.data(), field.size(), " %.*f", precision, values[i]);
      field.resize(static_cast<size_t>(n));
      out += field;
    }
    out += '\n';
  }
  return out;
}

}  // namespace limner
