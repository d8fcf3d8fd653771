// PCD reading: ascii / binary / binary_compressed round trips written by hand
// (binary_compressed with an all-literal LZF stream, which is valid LZF), the
// real OpenCalib scan, streaming, and malformed files.
#include "engine/io/pcd_io.h"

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

using limner::testing::ExpectErrorStartsWith;
using limner::testing::TempDir;

void WriteFile(const std::string& path, const std::string& content) {
  std::ofstream out(path, std::ios::binary);
  out.write(content.data(), static_cast<std::streamsize>(content.size()));
}

struct Field {
  std::string name;
  char type;  // F, I, U
  int size;
};

void Encode(const Field& f, double v, std::string* out) {
  char b[8];
  if (f.type == 'F' && f.size == 4) {
    const float x = static_cast<float>(v);
    std::memcpy(b, &x, 4);
  } else if (f.type == 'F') {
    std::memcpy(b, &v, 8);
  } else if (f.type == 'U' && f.size == 1) {
    b[0] = static_cast<char>(static_cast<uint8_t>(v));
  } else if (f.type == 'U' && f.size == 2) {
    const uint16_t x = static_cast<uint16_t>(v);
    std::memcpy(b, &x, 2);
  } else if (f.type == 'U') {
    const uint32_t x = static_cast<uint32_t>(v);
    std::memcpy(b, &x, 4);
  } else if (f.size == 2) {
    const int16_t x = static_cast<int16_t>(v);
    std::memcpy(b, &x, 2);
  } else {
    const int32_t x = static_cast<int32_t>(v);
    std::memcpy(b, &x, 4);
  }
  out->append(b, f.size);
}

std::string Ascii(const Field& f, double v) {
  char buf[64];
  if (f.type == 'F' && f.size == 4) {
    std::snprintf(buf, sizeof(buf), "%.9g", static_cast<double>(static_cast<float>(v)));
  } else if (f.type == 'F') {
    std::snprintf(buf, sizeof(buf), "%.17g", v);
  } else {
    std::snprintf(buf, sizeof(buf), "%lld", static_cast<long long>(v));
  }
  return buf;
}

struct PcdSpec {
  std::vector<Field> fields;
  std::vector<std::vector<double>> rows;
  std::string data = "binary";
  uint64_t width = 0;  // 0: rows.size()
  uint64_t height = 1;
  int64_t points = -1;  // -1: width*height
};

std::string Header(const PcdSpec& s) {
  std::string names, sizes, types, counts;
  for (const Field& f : s.fields) {
    names += " " + f.name;
    sizes += " " + std::to_string(f.size);
    types += std::string(" ") + f.type;
    counts += " 1";
  }
  const uint64_t width = s.width ? s.width : s.rows.size() / s.height;
  const uint64_t points = s.points >= 0 ? static_cast<uint64_t>(s.points) : width * s.height;
  return "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS" + names + "\nSIZE" +
         sizes + "\nTYPE" + types + "\nCOUNT" + counts + "\nWIDTH " + std::to_string(width) +
         "\nHEIGHT " + std::to_string(s.height) + "\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS " +
         std::to_string(points) + "\nDATA " + s.data + "\n";
}

std::string MakePcd(const PcdSpec& s) {
  std::string out = Header(s);
  if (s.data == "ascii") {
    for (const auto& row : s.rows) {
      for (size_t j = 0; j < s.fields.size(); ++j) {
        out += (j ? " " : "") + Ascii(s.fields[j], row[j]);
      }
      out += "\n";
    }
  } else if (s.data == "binary") {
    for (const auto& row : s.rows) {
      for (size_t j = 0; j < s.fields.size(); ++j) Encode(s.fields[j], row[j], &out);
    }
  } else {
    // Column-major body, then LZF made only of literal runs (<= 32 bytes each).
    std::string raw;
    for (size_t j = 0; j < s.fields.size(); ++j) {
      for (const auto& row : s.rows) Encode(s.fields[j], row[j], &raw);
    }
    std::string lzf;
    for (size_t i = 0; i < raw.size(); i += 32) {
      const size_t n = std::min<size_t>(32, raw.size() - i);
      lzf += static_cast<char>(n - 1);
      lzf.append(raw, i, n);
    }
    const uint32_t sizes[2] = {static_cast<uint32_t>(lzf.size()),
                               static_cast<uint32_t>(raw.size())};
    out.append(reinterpret_cast<const char*>(sizes), 8);
    out += lzf;
  }
  return out;
}

double AsStored(const Field& f, double v) { return f.type == 'F' && f.size == 4 ? float(v) : v; }

PcdSpec LidarSpec(const std::string& data, size_t n) {
  PcdSpec s;
  s.data = data;
  s.fields = {{"x", 'F', 4},         {"y", 'F', 4},    {"z", 'F', 4},
              {"intensity", 'F', 4}, {"ring", 'U', 2}, {"timestamp", 'F', 8}};
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> coord(-80, 80);
  for (size_t i = 0; i < n; ++i) {
    s.rows.push_back({coord(rng), coord(rng), coord(rng) * 0.1, double(i % 256), double(i % 32),
                      1.69e9 + i * 1e-5});
  }
  return s;
}

// xyz are the columns x_col, x_col + 1, x_col + 2.
void ExpectSame(const PcdSpec& s, const PointCloud& cloud, int intensity_col, int time_col,
                int x_col = 0) {
  ASSERT_EQ(cloud.size(), s.rows.size());
  EXPECT_EQ(cloud.has_intensity(), intensity_col >= 0);
  EXPECT_EQ(cloud.timestamp.size(), time_col >= 0 ? s.rows.size() : 0u);
  for (size_t i = 0; i < s.rows.size(); ++i) {
    for (int a = 0; a < 3; ++a) {
      ASSERT_EQ(cloud.positions[i][a], AsStored(s.fields[x_col + a], s.rows[i][x_col + a])) << i;
    }
    if (intensity_col >= 0) {
      ASSERT_EQ(cloud.intensity[i],
                float(AsStored(s.fields[intensity_col], s.rows[i][intensity_col])));
    }
    if (time_col >= 0) {
      ASSERT_EQ(cloud.timestamp[i], s.rows[i][time_col]);
    }
  }
}

class PcdRoundTrip : public ::testing::TestWithParam<std::string> {};

TEST_P(PcdRoundTrip, LidarFieldsExactly) {
  TempDir tmp;
  const PcdSpec s = LidarSpec(GetParam(), 2001);
  const std::string path = tmp.Path("map.pcd");
  WriteFile(path, MakePcd(s));
  const PointCloud cloud = ReadMap(path);
  ExpectSame(s, cloud, 3, 5);

  std::unique_ptr<PointReader> reader = OpenPointReader(path);
  EXPECT_EQ(reader->header().point_count, 2001u);
  EXPECT_TRUE(reader->header().has_intensity);
  EXPECT_TRUE(reader->header().has_timestamp);
  PointCloud streamed;
  const size_t sizes[] = {3, 1, 999, 17};
  for (int call = 0; reader->ReadChunk(sizes[call % 4], &streamed) > 0; ++call) {
  }
  EXPECT_EQ(streamed.positions, cloud.positions);
  EXPECT_EQ(streamed.intensity, cloud.intensity);
  EXPECT_EQ(streamed.timestamp, cloud.timestamp);
}

TEST_P(PcdRoundTrip, DoubleCoordinatesUcharIntensityOrganized) {
  TempDir tmp;
  PcdSpec s;
  s.data = GetParam();
  s.fields = {{"rgb", 'U', 4}, {"x", 'F', 8}, {"y", 'F', 8}, {"z", 'F', 8}, {"intensity", 'U', 1}};
  s.height = 3;
  for (int i = 0; i < 30; ++i) {
    s.rows.push_back(
        {double(i * 1000), 500000.123456789 + i, 5400000.5 - i, 1e-3 * i, double(i * 7)});
  }
  const std::string path = tmp.Path("map.pcd");
  WriteFile(path, MakePcd(s));
  ExpectSame(s, ReadMap(path, MapFormat::kPcd), 4, -1, 1);
}

TEST_P(PcdRoundTrip, NoIntensity) {
  TempDir tmp;
  PcdSpec s;
  s.data = GetParam();
  s.fields = {{"x", 'F', 4}, {"y", 'F', 4}, {"z", 'F', 4}};
  s.rows = {{1, 2, 3}, {-4, 5.5, 6.25}};
  const std::string path = tmp.Path("map.pcd");
  WriteFile(path, MakePcd(s));
  ExpectSame(s, ReadMap(path), -1, -1);
}

INSTANTIATE_TEST_SUITE_P(AllKinds, PcdRoundTrip,
                         ::testing::Values("ascii", "binary", "binary_compressed"));

TEST(PcdReader, RealOpenCalibScan) {
  const std::string path = std::string(LIMNER_TEST_DATA_DIR) + "/opencalib/ours1/map.pcd";
  if (!fs::exists(path)) GTEST_SKIP() << path << " not present";
  const PointCloud cloud = ReadMap(path);
  ASSERT_EQ(cloud.size(), 101340u);
  ASSERT_TRUE(cloud.has_intensity());
  EXPECT_EQ(cloud.intensity.size(), cloud.size());
  EXPECT_EQ(cloud.timestamp.size(), cloud.size());
  Eigen::Vector3d lo = cloud.positions[0], hi = cloud.positions[0];
  float max_intensity = 0;
  for (size_t i = 0; i < cloud.size(); ++i) {
    ASSERT_TRUE(cloud.positions[i].allFinite()) << i;
    lo = lo.cwiseMin(cloud.positions[i]);
    hi = hi.cwiseMax(cloud.positions[i]);
    max_intensity = std::max(max_intensity, cloud.intensity[i]);
  }
  EXPECT_GT((hi - lo).norm(), 10.0);  // a real scene, not zeros
  EXPECT_GT(max_intensity, 0.0f);
}

// --- Malformed files. ---

TEST(PcdReaderErrors, MissingXField) {
  TempDir tmp;
  PcdSpec s;
  s.fields = {{"u", 'F', 4}, {"y", 'F', 4}, {"z", 'F', 4}};
  s.rows = {{1, 2, 3}};
  const std::string path = tmp.Path("nox.pcd");
  WriteFile(path, MakePcd(s));
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "no field 'x'"});
  s.fields[0] = {"x", 'U', 4};
  WriteFile(path, MakePcd(s));
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "'x'", "F4 or F8"});
}

TEST(PcdReaderErrors, PointsDisagreesWithWidthTimesHeight) {
  TempDir tmp;
  PcdSpec s = LidarSpec("binary", 10);
  s.points = 11;
  const std::string path = tmp.Path("points.pcd");
  WriteFile(path, MakePcd(s));
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "POINTS 11", "WIDTH*HEIGHT", "10"});
}

TEST(PcdReaderErrors, BinaryBodyShorterThanDeclared) {
  TempDir tmp;
  PcdSpec s = LidarSpec("binary", 100);
  const std::string header = Header(s);
  std::string content = MakePcd(s);
  content.resize(content.size() - 30 * 26 - 7);  // point size 4 * 4 + 2 + 8 = 26
  const std::string path = tmp.Path("short.pcd");
  WriteFile(path, content);
  ExpectErrorStartsWith(
      [&] { ReadMap(path); },
      {path, "truncated", "100 points of 26 bytes", "from byte " + std::to_string(header.size()),
       "data ends at byte " + std::to_string(content.size()), "inside point 69"});
}

TEST(PcdReaderErrors, CompressedSizeBeyondFile) {
  TempDir tmp;
  const PcdSpec s = LidarSpec("binary_compressed", 100);
  std::string content = MakePcd(s);
  const size_t header = Header(s).size();
  content.resize(content.size() - 100);
  const std::string path = tmp.Path("cut.pcd");
  WriteFile(path, content);
  ExpectErrorStartsWith(
      [&] { ReadMap(path); },
      {path, "truncated", "compressed size field", "from byte " + std::to_string(header + 8),
       "data ends at byte " + std::to_string(content.size())});
  // Uncompressed size that disagrees with POINTS * point size.
  content = MakePcd(s);
  const uint32_t wrong = 12345;
  std::memcpy(&content[header + 4], &wrong, 4);
  WriteFile(path, content);
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "uncompressed size field says 12345"});
  content.resize(header + 3);
  WriteFile(path, content);
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "8-byte size header"});
}

TEST(PcdReaderErrors, UnknownDataKindTypeAndVersion) {
  TempDir tmp;
  PcdSpec s = LidarSpec("binary_lz4", 3);
  const std::string path = tmp.Path("kind.pcd");
  WriteFile(path, MakePcd(s));
  ExpectErrorStartsWith([&] { ReadMap(path); },
                        {path, "unknown DATA kind 'binary_lz4'", "line 11"});
  s = LidarSpec("binary", 3);
  s.fields[4].type = 'Q';
  WriteFile(path, MakePcd(s));
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "field 'ring'", "TYPE 'Q'"});
  s.fields[4] = {"ring", 'F', 2};
  WriteFile(path, MakePcd(s));
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "field 'ring'", "SIZE 2"});
  std::string content = MakePcd(LidarSpec("binary", 3));
  content.replace(content.find("VERSION 0.7"), 11, "VERSION 0.9");
  WriteFile(path, content);
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "version '0.9'"});
}

TEST(PcdReaderErrors, BadMagicAndMissingLines) {
  TempDir tmp;
  const std::string path = tmp.Path("bad.pcd");
  WriteFile(path, "ply\nformat ascii 1.0\n");
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "bad magic"});
  WriteFile(path, "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\n");
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "no DATA line"});
  WriteFile(path, "VERSION 0.7\nFIELDS x y z\nSIZE 4 4\nTYPE F F F\nWIDTH 1\nDATA ascii\n1 2 3\n");
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "3 FIELDS but 2 SIZE"});
  WriteFile(path,
            "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nSTUFF 3\nDATA ascii\n");
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "unknown PCD header keyword 'STUFF'"});
  ExpectErrorStartsWith([&] { ReadMap(tmp.Path("none.pcd")); },
                        {tmp.Path("none.pcd"), "cannot open"});
}

TEST(PcdReaderErrors, AsciiShortBodyAndBadLine) {
  TempDir tmp;
  PcdSpec s = LidarSpec("ascii", 20);
  s.points = 25;
  s.width = 25;
  const std::string path = tmp.Path("ascii.pcd");
  WriteFile(path, MakePcd(s));
  // 11 header lines + 20 points.
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "truncated", "line 31", "20 of 25 points"});
  std::string content = MakePcd(LidarSpec("ascii", 20));
  const size_t line5 = [&] {
    size_t at = 0;
    for (int i = 0; i < 11 + 4; ++i) at = content.find('\n', at) + 1;
    return at;
  }();
  content.insert(line5, "1 2 3\n");
  WriteFile(path, content);
  ExpectErrorStartsWith([&] { ReadMap(path); },
                        {path, "line 16", "point 4", "3 values", "declares 6"});
}

TEST(PcdReaderErrors, AsciiValueThatIsNoNumberNamesLineAndField) {
  TempDir tmp;
  const std::string path = tmp.Path("word.pcd");
  std::string content = MakePcd(LidarSpec("ascii", 20));
  // Point 4 (line 16): its third value, z, becomes a word.
  size_t at = 0;
  for (int i = 0; i < 11 + 4; ++i) at = content.find('\n', at) + 1;
  for (int v = 0; v < 2; ++v) at = content.find(' ', at) + 1;
  content.replace(at, content.find(' ', at) - at, "abc");
  WriteFile(path, content);
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "line 16", "point 4", "field 'z'", "'abc'"});
}

TEST(PcdReaderErrors, NanCoordinateNamesPointAndLocation) {
  TempDir tmp;
  const std::string path = tmp.Path("nan.pcd");
  for (const std::string kind : {"ascii", "binary", "binary_compressed"}) {
    PcdSpec s = LidarSpec(kind, 50);
    s.rows[23][2] = std::numeric_limits<double>::quiet_NaN();
    WriteFile(path, MakePcd(s));
    std::string where;
    if (kind == "ascii") {
      where = "line " + std::to_string(11 + 24);
    } else if (kind == "binary") {
      where = "byte offset " + std::to_string(Header(s).size() + 23 * 26 + 8);
    } else {
      where = "byte offset " + std::to_string(2 * 4 * 50 + 23 * 4) + " of the decompressed data";
    }
    ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "point 23", where, "coordinate z", "nan"});
  }
}

}  // namespace
}  // namespace limner
