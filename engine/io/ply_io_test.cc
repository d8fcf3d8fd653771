// PLY reading (every format and scalar type, streaming, malformed files),
// the colored-output writer/reader and the plain map writer; plus the format
// dispatch in point_reader.cc.
#include "engine/io/ply_io.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "engine/core/check.h"
#include "engine/io/point_reader.h"
#include "tests/support/expect_error.h"
#include "tests/support/temp_dir.h"

namespace limner {
namespace {

namespace fs = std::filesystem;

// Runs fn, expects a limner::Error whose message contains every needle.

using limner::testing::ExpectErrorContains;
using limner::testing::TempDir;

void WriteFile(const std::string& path, const std::string& content) {
  std::ofstream out(path, std::ios::binary);
  out.write(content.data(), static_cast<std::streamsize>(content.size()));
}

// --- A hand-written PLY encoder, independent of the code under test. ---

struct Prop {
  std::string type;
  std::string name;
};

size_t SizeOf(const std::string& type) {
  if (type == "char" || type == "uchar" || type == "int8" || type == "uint8") return 1;
  if (type == "short" || type == "ushort" || type == "int16" || type == "uint16") return 2;
  if (type == "double" || type == "float64") return 8;
  return 4;
}

void AppendBinary(const std::string& type, double v, bool big_endian, std::string* out) {
  char bytes[8];
  const size_t n = SizeOf(type);
  if (type == "float" || type == "float32") {
    const float f = static_cast<float>(v);
    std::memcpy(bytes, &f, 4);
  } else if (type == "double" || type == "float64") {
    std::memcpy(bytes, &v, 8);
  } else if (type == "char" || type == "int8") {
    const int8_t x = static_cast<int8_t>(v);
    std::memcpy(bytes, &x, 1);
  } else if (type == "uchar" || type == "uint8") {
    const uint8_t x = static_cast<uint8_t>(v);
    std::memcpy(bytes, &x, 1);
  } else if (type == "short" || type == "int16") {
    const int16_t x = static_cast<int16_t>(v);
    std::memcpy(bytes, &x, 2);
  } else if (type == "ushort" || type == "uint16") {
    const uint16_t x = static_cast<uint16_t>(v);
    std::memcpy(bytes, &x, 2);
  } else if (type == "int" || type == "int32") {
    const int32_t x = static_cast<int32_t>(v);
    std::memcpy(bytes, &x, 4);
  } else {
    const uint32_t x = static_cast<uint32_t>(v);
    std::memcpy(bytes, &x, 4);
  }
  if (big_endian) std::reverse(bytes, bytes + n);
  out->append(bytes, n);
}

std::string AsciiValue(const std::string& type, double v) {
  char buf[64];
  if (type == "float" || type == "float32") {
    std::snprintf(buf, sizeof(buf), "%.9g", static_cast<double>(static_cast<float>(v)));
  } else if (type == "double" || type == "float64") {
    std::snprintf(buf, sizeof(buf), "%.17g", v);
  } else {
    std::snprintf(buf, sizeof(buf), "%lld", static_cast<long long>(v));
  }
  return buf;
}

// Builds a PLY with one vertex element (props, rows) and optionally extra
// header/body text for other elements before (`before_header`, `before_body`)
// and after (`after_header`, `after_body`) the vertex element.
struct PlySpec {
  std::string format = "binary_little_endian";
  std::vector<Prop> props;
  std::vector<std::vector<double>> rows;
  std::string before_header, before_body, after_header, after_body;
  int64_t declared_count = -1;  // -1: rows.size()
};

std::string MakePly(const PlySpec& s) {
  std::string out = "ply\nformat " + s.format + " 1.0\ncomment test file\nobj_info made by hand\n";
  out += s.before_header;
  out += "element vertex " +
         std::to_string(s.declared_count >= 0 ? s.declared_count
                                              : static_cast<int64_t>(s.rows.size())) +
         "\n";
  for (const Prop& p : s.props) out += "property " + p.type + " " + p.name + "\n";
  out += s.after_header;
  out += "end_header\n";
  out += s.before_body;
  const bool ascii = s.format == "ascii";
  const bool be = s.format == "binary_big_endian";
  for (const auto& row : s.rows) {
    for (size_t j = 0; j < s.props.size(); ++j) {
      if (ascii) {
        out += (j ? " " : "") + AsciiValue(s.props[j].type, row[j]);
      } else {
        AppendBinary(s.props[j].type, row[j], be, &out);
      }
    }
    if (ascii) out += "\n";
  }
  out += s.after_body;
  return out;
}

double RoundAs(const std::string& type, double v) {
  if (type == "float" || type == "float32") return static_cast<float>(v);
  return v;
}

// Random map rows: flags(uchar), x, y, z, [intensity], ring(ushort), [timestamp].
struct MapCase {
  std::string format;
  std::string coord_type;
  bool intensity;
};

// Readable parameters in test logs (gtest prints raw bytes otherwise).
void PrintTo(const MapCase& c, std::ostream* os) {
  *os << c.format << " " << c.coord_type << (c.intensity ? " +intensity" : "");
}

std::string CaseName(const ::testing::TestParamInfo<MapCase>& info) {
  return info.param.format + "_" + info.param.coord_type +
         (info.param.intensity ? "_intensity" : "_plain");
}

class PlyRoundTrip : public ::testing::TestWithParam<MapCase> {};

TEST_P(PlyRoundTrip, ReadsEveryPointExactly) {
  const MapCase& c = GetParam();
  TempDir tmp;
  PlySpec spec;
  spec.format = c.format;
  spec.props = {{"uchar", "flags"}, {c.coord_type, "x"}, {c.coord_type, "y"}, {c.coord_type, "z"}};
  if (c.intensity) spec.props.push_back({"ushort", "intensity"});
  spec.props.push_back({"int16", "ring"});
  if (c.intensity) spec.props.push_back({"double", "timestamp"});
  // A face element after the vertices, with a list property: must be ignored.
  spec.after_header = "element face 2\nproperty list uchar int vertex_indices\nproperty uchar f\n";
  if (c.format == "ascii") {
    spec.after_body = "3 0 1 2 7\n4 0 1 2 3 8\n";
  }
  std::mt19937 rng(42);
  std::uniform_real_distribution<double> coord(-2000.0, 2000.0);
  const size_t n = 1237;
  for (size_t i = 0; i < n; ++i) {
    std::vector<double> row = {double(i % 256), coord(rng), coord(rng), coord(rng)};
    if (c.intensity) row.push_back(double(i * 37 % 65536));
    row.push_back(double(int(i % 128) - 64));
    if (c.intensity) row.push_back(1.7e9 + i * 1e-4);
    spec.rows.push_back(row);
  }
  if (c.format != "ascii") {
    // Binary face records: count (uchar) + ints + uchar.
    const bool be = c.format == "binary_big_endian";
    std::string body;
    for (int f = 0; f < 2; ++f) {
      const int k = 3 + f;
      AppendBinary("uchar", k, be, &body);
      for (int j = 0; j < k; ++j) AppendBinary("int", j, be, &body);
      AppendBinary("uchar", 7 + f, be, &body);
    }
    spec.after_body = body;
  }
  const std::string path = tmp.Path("map.ply");
  WriteFile(path, MakePly(spec));

  const PointCloud cloud = ReadMap(path);
  ASSERT_EQ(cloud.size(), n);
  EXPECT_EQ(cloud.has_intensity(), c.intensity);
  EXPECT_EQ(cloud.timestamp.size(), c.intensity ? n : 0);
  for (size_t i = 0; i < n; ++i) {
    const auto& row = spec.rows[i];
    ASSERT_EQ(cloud.positions[i].x(), RoundAs(c.coord_type, row[1])) << i;
    ASSERT_EQ(cloud.positions[i].y(), RoundAs(c.coord_type, row[2])) << i;
    ASSERT_EQ(cloud.positions[i].z(), RoundAs(c.coord_type, row[3])) << i;
    if (c.intensity) {
      ASSERT_EQ(cloud.intensity[i], static_cast<float>(row[4])) << i;
      ASSERT_EQ(cloud.timestamp[i], row[6]) << i;
    }
  }

  // Streaming with odd chunk sizes gives the same points.
  std::unique_ptr<PointReader> reader = OpenPointReader(path);
  EXPECT_EQ(reader->header().point_count, n);
  EXPECT_EQ(reader->header().has_intensity, c.intensity);
  PointCloud streamed;
  const size_t sizes[] = {1, 7, 333, 2, 1000003};
  size_t calls = 0;
  for (;;) {
    const size_t got = reader->ReadChunk(sizes[calls % 5], &streamed);
    if (got == 0) break;
    EXPECT_LE(got, sizes[calls % 5]);
    ++calls;
  }
  EXPECT_EQ(reader->ReadChunk(10, &streamed), 0u);
  ASSERT_EQ(streamed.size(), n);
  EXPECT_EQ(streamed.positions, cloud.positions);
  EXPECT_EQ(streamed.intensity, cloud.intensity);
  EXPECT_EQ(streamed.timestamp, cloud.timestamp);
}

INSTANTIATE_TEST_SUITE_P(AllFormats, PlyRoundTrip,
                         ::testing::Values(MapCase{"ascii", "float", false},
                                           MapCase{"ascii", "double", true},
                                           MapCase{"ascii", "float", true},
                                           MapCase{"binary_little_endian", "float", false},
                                           MapCase{"binary_little_endian", "float", true},
                                           MapCase{"binary_little_endian", "double", true},
                                           MapCase{"binary_little_endian", "float64", false},
                                           MapCase{"binary_big_endian", "float", true},
                                           MapCase{"binary_big_endian", "double", false},
                                           MapCase{"binary_big_endian", "float32", true}),
                         CaseName);

TEST(PlyReader, EveryScalarTypeAndAliasesForIntensityAndTime) {
  TempDir tmp;
  const std::vector<std::string> types = {"char",   "uchar", "short", "ushort", "int",
                                          "uint",   "float", "int8",  "uint8",  "int16",
                                          "uint16", "int32", "uint32"};
  for (const std::string format : {"ascii", "binary_little_endian", "binary_big_endian"}) {
    for (const std::string& type : types) {
      PlySpec spec;
      spec.format = format;
      spec.props = {{"double", "x"},
                    {"float", "y"},
                    {"double", "z"},
                    {type, "reflectivity"},
                    {type, "gps_time"}};
      // Values that fit every type, negative ones only for the signed types.
      const bool is_signed = type == "char" || type == "int8" || type == "short" ||
                             type == "int16" || type == "int" || type == "int32" || type == "float";
      for (int i = 0; i < 50; ++i) {
        spec.rows.push_back({i * 0.5, -i * 0.25, 3.0, double(i), is_signed ? 20.0 - i : 20.0 + i});
      }
      const std::string path = tmp.Path(format + "_" + type + ".ply");
      WriteFile(path, MakePly(spec));
      const PointCloud cloud = ReadMap(path, MapFormat::kPly);
      ASSERT_EQ(cloud.size(), 50u) << type;
      ASSERT_TRUE(cloud.has_intensity()) << type;
      ASSERT_EQ(cloud.timestamp.size(), 50u) << type;
      for (int i = 0; i < 50; ++i) {
        EXPECT_EQ(cloud.positions[i].x(), i * 0.5);
        EXPECT_EQ(cloud.positions[i].y(), -i * 0.25);
        EXPECT_EQ(cloud.intensity[i], float(i)) << format << " " << type;
        EXPECT_EQ(cloud.timestamp[i], is_signed ? 20.0 - i : 20.0 + i) << format << " " << type;
      }
    }
  }
  // The other names.
  for (const auto& [iname, tname] : std::vector<std::pair<std::string, std::string>>{
           {"intensity", "timestamp"}, {"scalar_intensity", "time"}, {"intensity", "t"}}) {
    PlySpec spec;
    spec.props = {
        {"float", "x"}, {"float", "y"}, {"float", "z"}, {"float", iname}, {"double", tname}};
    spec.rows = {{1, 2, 3, 4, 5}};
    const std::string path = tmp.Path(iname + tname + ".ply");
    WriteFile(path, MakePly(spec));
    const PointCloud cloud = ReadMap(path);
    ASSERT_TRUE(cloud.has_intensity()) << iname;
    ASSERT_EQ(cloud.timestamp.size(), 1u) << tname;
    EXPECT_EQ(cloud.intensity[0], 4.0f);
    EXPECT_EQ(cloud.timestamp[0], 5.0);
  }
}

TEST(PlyReader, SkipsElementsBeforeVertexIncludingLists) {
  TempDir tmp;
  for (const std::string format : {"ascii", "binary_little_endian", "binary_big_endian"}) {
    PlySpec spec;
    spec.format = format;
    spec.props = {{"float", "x"}, {"float", "y"}, {"float", "z"}};
    spec.rows = {{1, 2, 3}, {4, 5, 6}, {7, 8, 9}};
    spec.before_header =
        "element camera 2\nproperty double fx\nproperty uchar id\n"
        "element tag 2\nproperty list uint16 char name\nproperty float w\n";
    if (format == "ascii") {
      spec.before_body = "500.5 1\n600.5 2\n3 65 66 67 0.5\n0 1.5\n";
    } else {
      const bool be = format == "binary_big_endian";
      std::string b;
      AppendBinary("double", 500.5, be, &b);
      AppendBinary("uchar", 1, be, &b);
      AppendBinary("double", 600.5, be, &b);
      AppendBinary("uchar", 2, be, &b);
      AppendBinary("uint16", 3, be, &b);
      b += "ABC";
      AppendBinary("float", 0.5, be, &b);
      AppendBinary("uint16", 0, be, &b);
      AppendBinary("float", 1.5, be, &b);
      spec.before_body = b;
    }
    const std::string path = tmp.Path(format + ".ply");
    WriteFile(path, MakePly(spec));
    const PointCloud cloud = ReadMap(path);
    ASSERT_EQ(cloud.size(), 3u) << format;
    EXPECT_EQ(cloud.positions[2], Eigen::Vector3d(7, 8, 9)) << format;
    EXPECT_FALSE(cloud.has_intensity());
  }
}

TEST(PlyReader, AsciiToleratesCrLfAndBlankLines) {
  TempDir tmp;
  const std::string path = tmp.Path("crlf.ply");
  WriteFile(path,
            "ply\r\nformat ascii 1.0\r\nelement vertex 2\r\nproperty float x\r\nproperty float "
            "y\r\nproperty float z\r\nend_header\r\n1 2 3\r\n\r\n  +4\t5 6  \r\n");
  const PointCloud cloud = ReadMap(path);
  ASSERT_EQ(cloud.size(), 2u);
  EXPECT_EQ(cloud.positions[1], Eigen::Vector3d(4, 5, 6));
}

TEST(PlyReader, EmptyMap) {
  TempDir tmp;
  PlySpec spec;
  spec.props = {{"float", "x"}, {"float", "y"}, {"float", "z"}};
  const std::string path = tmp.Path("empty.ply");
  WriteFile(path, MakePly(spec));
  EXPECT_EQ(ReadMap(path).size(), 0u);
}

// --- Malformed files. ---

PlySpec SimpleSpec(const std::string& format, size_t n) {
  PlySpec spec;
  spec.format = format;
  spec.props = {{"float", "x"}, {"float", "y"}, {"float", "z"}};
  for (size_t i = 0; i < n; ++i) spec.rows.push_back({double(i), 1.0, 2.0});
  return spec;
}

TEST(PlyReaderErrors, BinaryBodyShorterThanHeaderCount) {
  TempDir tmp;
  PlySpec spec = SimpleSpec("binary_little_endian", 50);
  spec.declared_count = 100;
  std::string content = MakePly(spec);
  content += "abcde";  // half a vertex more
  const std::string path = tmp.Path("short.ply");
  WriteFile(path, content);
  const size_t header_size = content.size() - 50 * 12 - 5;
  ExpectErrorContains(
      [&] { OpenPlyReader(path); },
      {path, "truncated", "100 vertices", "ends at byte " + std::to_string(content.size()),
       "inside vertex 50", "starting at byte " + std::to_string(header_size)});
}

TEST(PlyReaderErrors, TruncatedInsideFixedElementBeforeVertex) {
  TempDir tmp;
  PlySpec spec = SimpleSpec("binary_little_endian", 0);
  spec.before_header = "element camera 1000\nproperty double fx\n";
  const std::string path = tmp.Path("cut.ply");
  WriteFile(path, MakePly(spec) + "12345678");
  ExpectErrorContains([&] { ReadMap(path); }, {path, "truncated", "element 'camera'"});
}

TEST(PlyReaderErrors, AsciiFewerLinesThanHeaderCount) {
  TempDir tmp;
  PlySpec spec = SimpleSpec("ascii", 40);
  spec.declared_count = 45;
  const std::string path = tmp.Path("short_ascii.ply");
  WriteFile(path, MakePly(spec));
  // 9 header lines (ply, format, comment, obj_info, element, 3 properties,
  // end_header) + 40 data lines.
  ExpectErrorContains([&] { ReadMap(path); }, {path, "truncated", "line 49", "40 of 45 vertices"});
}

TEST(PlyReaderErrors, AsciiDeclaredCountFarBeyondBody) {
  TempDir tmp;
  PlySpec spec = SimpleSpec("ascii", 3);
  spec.declared_count = 1000000000000;
  const std::string path = tmp.Path("huge.ply");
  WriteFile(path, MakePly(spec));
  ExpectErrorContains([&] { OpenPlyReader(path); }, {path, "truncated", "1000000000000"});
}

TEST(PlyReaderErrors, NanCoordinateBinaryNamesVertexAndByte) {
  TempDir tmp;
  for (const std::string format : {"binary_little_endian", "binary_big_endian"}) {
    PlySpec spec = SimpleSpec(format, 30);
    spec.rows[17][1] = std::numeric_limits<double>::quiet_NaN();
    const std::string content = MakePly(spec);
    const size_t header_size = content.size() - 30 * 12;
    const std::string path = tmp.Path("nan.ply");
    WriteFile(path, content);
    ExpectErrorContains([&] { ReadMap(path); },
                        {path, "vertex 17", "byte offset " + std::to_string(header_size + 17 * 12),
                         "coordinate y", "nan"});
  }
}

TEST(PlyReaderErrors, InfCoordinateAscciNamesLine) {
  TempDir tmp;
  PlySpec spec = SimpleSpec("ascii", 30);
  const std::string path = tmp.Path("inf.ply");
  std::string content = MakePly(spec);
  // Vertex 4 is on line 9 + 5 = 14.
  const std::string needle = "\n4 1 2\n";
  content.replace(content.find(needle), needle.size(), "\n4 1 inf\n");
  WriteFile(path, content);
  ExpectErrorContains([&] { ReadMap(path); }, {path, "line 14", "vertex 4", "coordinate z", "inf"});

  content.replace(content.find("\n4 1 inf\n"), 9, "\n4 1 abc\n");
  WriteFile(path, content);
  ExpectErrorContains([&] { ReadMap(path); }, {path, "line 14", "property 'z'", "'abc'"});

  content.replace(content.find("\n4 1 abc\n"), 9, "\n4 1\n");
  WriteFile(path, content);
  ExpectErrorContains([&] { ReadMap(path); }, {path, "line 14", "missing 'z'"});
}

TEST(PlyReaderErrors, UnknownPropertyType) {
  TempDir tmp;
  PlySpec spec = SimpleSpec("binary_little_endian", 1);
  spec.props.push_back({"float128", "weird"});
  const std::string path = tmp.Path("type.ply");
  WriteFile(path, MakePly(spec));
  ExpectErrorContains([&] { OpenPlyReader(path); },
                      {path, "property 'weird'", "unknown type 'float128'", "header line 9"});
}

TEST(PlyReaderErrors, MissingXAndIntegerCoordinates) {
  TempDir tmp;
  PlySpec spec;
  spec.props = {{"float", "u"}, {"float", "y"}, {"float", "z"}};
  spec.rows = {{1, 2, 3}};
  const std::string path = tmp.Path("nox.ply");
  WriteFile(path, MakePly(spec));
  ExpectErrorContains([&] { ReadMap(path); }, {path, "no property 'x'"});

  spec.props = {{"int", "x"}, {"float", "y"}, {"float", "z"}};
  WriteFile(path, MakePly(spec));
  ExpectErrorContains([&] { ReadMap(path); }, {path, "'x'", "type 'int'", "float or double"});
}

TEST(PlyReaderErrors, BadMagicFormatAndHeader) {
  TempDir tmp;
  const std::string path = tmp.Path("bad.ply");
  WriteFile(path, "PLY\nformat ascii 1.0\nend_header\n");
  ExpectErrorContains([&] { ReadMap(path); }, {path, "bad magic"});
  WriteFile(path, "");
  ExpectErrorContains([&] { ReadMap(path); }, {path, "empty"});
  WriteFile(path, "ply\nformat binary_middle_endian 1.0\nend_header\n");
  ExpectErrorContains([&] { ReadMap(path); }, {path, "binary_middle_endian", "header line 2"});
  WriteFile(path, "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n");
  ExpectErrorContains([&] { ReadMap(path); }, {path, "end_header"});
  WriteFile(path, "ply\nformat ascii 1.0\nelement face 1\nproperty float x\nend_header\n1\n");
  ExpectErrorContains([&] { ReadMap(path); }, {path, "no 'vertex' element"});
  WriteFile(path,
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty list uchar float x\nend_header\n");
  ExpectErrorContains([&] { ReadMap(path); }, {path, "list property 'x'"});
  WriteFile(path, "ply\nformat ascii 1.0\nelement vertex x1\nend_header\n");
  ExpectErrorContains([&] { ReadMap(path); }, {path, "invalid count 'x1'"});
  WriteFile(path, "ply\nformat ascii 1.0\nbogus line\nend_header\n");
  ExpectErrorContains([&] { ReadMap(path); }, {path, "unknown PLY header keyword 'bogus'"});
  ExpectErrorContains([&] { ReadMap(tmp.Path("missing.ply")); }, {"missing.ply", "cannot open"});
}

TEST(PlyReaderErrors, MessagesStartWithThePath) {
  TempDir tmp;
  PlySpec spec = SimpleSpec("binary_little_endian", 5);
  spec.declared_count = 6;
  const std::string path = tmp.Path("p.ply");
  WriteFile(path, MakePly(spec));
  try {
    ReadMap(path);
    FAIL();
  } catch (const Error& e) {
    EXPECT_EQ(std::string(e.what()).rfind(path, 0), 0u) << e.what();
  }
}

// --- Colored output. ---

ColoredCloud MakeColored(size_t n) {
  ColoredCloud c;
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> coord(-1e6, 1e6);
  for (size_t i = 0; i < n; ++i) {
    c.positions.emplace_back(coord(rng), coord(rng), coord(rng) * 1e-3);
    c.rgb.push_back({uint8_t(i), uint8_t(i * 3), uint8_t(255 - i % 256)});
    c.source_index.push_back(static_cast<uint32_t>(n - 1 - i));
    c.image_id.push_back(i % 5 == 0 ? -1 : static_cast<int32_t>(i % 17));
    c.score.push_back(static_cast<float>(i) * 0.125f);
  }
  return c;
}

TEST(ColoredPly, WriteThenReadIsExactAndLeavesNoTemporaryFile) {
  TempDir tmp;
  const std::string path = tmp.Path("colored.ply");
  const ColoredCloud in = MakeColored(3001);
  WriteColoredPly(path, in);
  size_t files = 0;
  for (const auto& entry : fs::directory_iterator(fs::path(tmp.path()))) {
    (void)entry;
    ++files;
  }
  EXPECT_EQ(files, 1u);
  // The exact header the SPEC fixes.
  std::ifstream f(path, std::ios::binary);
  std::string header, line;
  while (std::getline(f, line) && line != "end_header") header += line + "\n";
  EXPECT_NE(header.find("format binary_little_endian 1.0\n"), std::string::npos);
  EXPECT_NE(header.find("element vertex 3001\nproperty double x\nproperty double y\nproperty "
                        "double z\nproperty uchar red\nproperty uchar green\nproperty uchar "
                        "blue\nproperty uint source_index\nproperty int image_id\nproperty "
                        "float score\n"),
            std::string::npos)
      << header;
  EXPECT_EQ(fs::file_size(path), header.size() + std::string("end_header\n").size() + 3001 * 39);

  const ColoredCloud out = ReadColoredPly(path);
  EXPECT_EQ(out.positions, in.positions);
  EXPECT_EQ(out.rgb, in.rgb);
  EXPECT_EQ(out.source_index, in.source_index);
  EXPECT_EQ(out.image_id, in.image_id);
  EXPECT_EQ(out.score, in.score);
  // It is also a valid map.
  EXPECT_EQ(ReadMap(path).positions, in.positions);
}

TEST(ColoredPly, ReadsOtherColoredPlyWithDefaults) {
  TempDir tmp;
  PlySpec spec;
  spec.format = "ascii";
  spec.props = {{"float", "x"},     {"float", "y"},    {"float", "z"},    {"uchar", "red"},
                {"uchar", "green"}, {"uchar", "blue"}, {"uchar", "alpha"}};
  spec.rows = {{1, 2, 3, 10, 20, 30, 255}, {4, 5, 6, 40, 50, 60, 255}};
  const std::string path = tmp.Path("other.ply");
  WriteFile(path, MakePly(spec));
  const ColoredCloud c = ReadColoredPly(path);
  ASSERT_EQ(c.size(), 2u);
  EXPECT_EQ(c.positions[1], Eigen::Vector3d(4, 5, 6));
  EXPECT_EQ(c.rgb[1], (Rgb{40, 50, 60}));
  EXPECT_EQ(c.source_index, (std::vector<uint32_t>{0, 1}));
  EXPECT_EQ(c.image_id, (std::vector<int32_t>{-1, -1}));
  EXPECT_EQ(c.score, (std::vector<float>{0, 0}));

  spec.props[4].name = "gren";
  WriteFile(path, MakePly(spec));
  ExpectErrorContains([&] { ReadColoredPly(path); }, {path, "'green'"});
}

TEST(ColoredPly, RejectsMismatchedSizesAndLeavesNothing) {
  TempDir tmp;
  const std::string path = tmp.Path("bad.ply");
  ColoredCloud c = MakeColored(10);
  c.score.pop_back();
  EXPECT_THROW(WriteColoredPly(path, c), Error);
  EXPECT_TRUE(fs::is_empty(fs::path(tmp.path())));
  c = MakeColored(10);
  c.positions[3].x() = std::nan("");
  ExpectErrorContains([&] { WriteColoredPly(path, c); }, {path, "point 3"});
  EXPECT_TRUE(fs::is_empty(fs::path(tmp.path())));
}

TEST(PlyReader, ReadPlyPropertyReturnsOneColumn) {
  TempDir tmp;
  for (const std::string format : {"ascii", "binary_big_endian"}) {
    PlySpec spec = SimpleSpec(format, 4);
    spec.props.push_back({"ushort", "visible_images"});
    for (size_t i = 0; i < 4; ++i) spec.rows[i].push_back(double(i * 3));
    const std::string path = tmp.Path("cols.ply");
    WriteFile(path, MakePly(spec));
    EXPECT_EQ(ReadPlyProperty(path, "visible_images"), (std::vector<double>{0, 3, 6, 9}));
    EXPECT_EQ(ReadPlyProperty(path, "x"), (std::vector<double>{0, 1, 2, 3}));
    ExpectErrorContains([&] { ReadPlyProperty(path, "nope"); }, {path, "'nope'"});
  }
}

// --- Plain map writer. ---

PointCloud MakeMap(size_t n, bool intensity, bool timestamp, double origin) {
  PointCloud c;
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> coord(-500.f, 500.f);
  for (size_t i = 0; i < n; ++i) {
    c.positions.emplace_back(origin + coord(rng), origin + coord(rng), coord(rng));
    if (intensity) c.intensity.push_back(static_cast<float>(i % 200));
    if (timestamp) c.timestamp.push_back(1.6e9 + 1e-5 * i);
  }
  return c;
}

TEST(PlyMapWriter, StreamsChunksAndRoundTrips) {
  TempDir tmp;
  const std::string path = tmp.Path("map.ply");
  const PointCloud all = MakeMap(10000, true, true, 0);
  {
    PlyMapWriter writer(path, all.size(), true, true);
    for (size_t start = 0; start < all.size(); start += 3333) {
      PointCloud chunk;
      const size_t end = std::min(all.size(), start + 3333);
      chunk.positions.assign(all.positions.begin() + start, all.positions.begin() + end);
      chunk.intensity.assign(all.intensity.begin() + start, all.intensity.begin() + end);
      chunk.timestamp.assign(all.timestamp.begin() + start, all.timestamp.begin() + end);
      writer.Append(chunk);
      EXPECT_FALSE(fs::exists(path));  // only the temporary file so far
    }
    writer.Commit();
  }
  const PointCloud back = ReadMap(path);
  EXPECT_EQ(back.positions, all.positions);  // float inputs: exact
  EXPECT_EQ(back.intensity, all.intensity);
  EXPECT_EQ(back.timestamp, all.timestamp);
  EXPECT_EQ(fs::file_size(path) - 10000 * (12 + 4 + 8),
            std::string("ply\nformat binary_little_endian 1.0\ncomment written by Limner\n"
                        "element vertex 10000\nproperty float x\nproperty float y\nproperty "
                        "float z\nproperty float intensity\nproperty double timestamp\n"
                        "end_header\n")
                .size());
}

TEST(PlyMapWriter, CountMismatchFailsAndLeavesNoFile) {
  TempDir tmp;
  const std::string path = tmp.Path("map.ply");
  {
    PlyMapWriter writer(path, 10, false, false);
    writer.Append(MakeMap(4, false, false, 0));
    ExpectErrorContains([&] { writer.Commit(); }, {path, "4 points appended but 10 declared"});
    ExpectErrorContains([&] { writer.Append(MakeMap(7, false, false, 0)); },
                        {path, "exceeds the declared 10"});
  }
  EXPECT_TRUE(fs::is_empty(fs::path(tmp.path())));
}

TEST(PlyMapWriter, FloatRefusesLossyLargeCoordinatesDoubleKeepsThem) {
  TempDir tmp;
  const std::string path = tmp.Path("utm.ply");
  PointCloud utm;
  utm.positions = {{500000.123456789, 5400000.987654321, 312.25}};
  ExpectErrorContains([&] { WritePointCloudPly(path, utm); },
                      {path, "point 0", "double precision"});
  EXPECT_FALSE(fs::exists(path));
  WritePointCloudPly(path, utm, /*double_precision=*/true);
  const PointCloud back = ReadMap(path);
  ASSERT_EQ(back.size(), 1u);
  EXPECT_EQ(back.positions[0], utm.positions[0]);
  EXPECT_FALSE(back.has_intensity());
  EXPECT_TRUE(back.timestamp.empty());

  PointCloud nan;
  nan.positions = {{0, 0, 0}, {1, std::numeric_limits<double>::infinity(), 0}};
  ExpectErrorContains([&] { WritePointCloudPly(path, nan, true); },
                      {path, "point 1", "non-finite"});
}

// --- Format dispatch. ---

TEST(PointReader, FormatFromNameAndPath) {
  EXPECT_EQ(ParseMapFormat("PLY"), MapFormat::kPly);
  EXPECT_EQ(ParseMapFormat("pcd"), MapFormat::kPcd);
  EXPECT_EQ(ParseMapFormat("Las"), MapFormat::kLas);
  ExpectErrorContains([] { ParseMapFormat("xyz"); }, {"'xyz'"});
  EXPECT_EQ(MapFormatFromPath("/a/b/map.PLY"), MapFormat::kPly);
  EXPECT_EQ(MapFormatFromPath("map.pcd"), MapFormat::kPcd);
  EXPECT_EQ(MapFormatFromPath("x.y/map.las"), MapFormat::kLas);
  ExpectErrorContains([] { MapFormatFromPath("/d/map.laz"); }, {"/d/map.laz", "LAZ"});
  ExpectErrorContains([] { MapFormatFromPath("/d/map.txt"); }, {"/d/map.txt", "'txt'"});
  ExpectErrorContains([] { MapFormatFromPath("/d/map"); }, {"/d/map"});
}

}  // namespace
}  // namespace limner
