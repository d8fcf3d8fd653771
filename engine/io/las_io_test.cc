// LAS reading: versions 1.2-1.4, point formats 0-3 and 6-8, extra bytes
// after the standard record, a VLR before the points, streaming, malformed
// headers and truncated bodies. Files are written by hand here.
#include "engine/io/las_io.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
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

template <typename T>
void Put(std::string* s, size_t at, T v) {
  if (s->size() < at + sizeof(T)) s->resize(at + sizeof(T), '\0');
  std::memcpy(&(*s)[at], &v, sizeof(T));
}

struct LasPoint {
  int32_t X, Y, Z;
  uint16_t intensity;
  double gps;
};

struct LasSpec {
  int minor = 2;
  int format = 0;
  int extra_bytes = 0;  // appended to each standard record
  uint8_t format_byte_flags = 0;
  double scale[3] = {0.001, 0.001, 0.01};
  double offset[3] = {500000.0, 5400000.0, 100.0};
  std::vector<LasPoint> points;
  int64_t legacy_count = -1;  // -1: the right value for the version/format
  int64_t count64 = -1;
  int record_length = -1;  // -1: standard + extra_bytes
};

size_t StandardLength(int format) {
  static const size_t kLen[] = {20, 28, 26, 34, 57, 63, 30, 36, 38, 59, 67};
  return kLen[format];
}

std::string MakeLas(const LasSpec& s) {
  const size_t header_size = s.minor >= 4 ? 375 : s.minor == 3 ? 235 : 227;
  const std::string vlr_payload = "projection would go here";
  const size_t vlr_size = 54 + vlr_payload.size();
  const size_t offset_to_points = header_size + vlr_size;
  const size_t record =
      s.record_length >= 0 ? s.record_length : StandardLength(s.format) + s.extra_bytes;
  std::string out(header_size, '\0');
  std::memcpy(&out[0], "LASF", 4);
  out[24] = 1;
  out[25] = static_cast<char>(s.minor);
  std::memcpy(&out[26], "limner test", 11);
  Put<uint16_t>(&out, 94, static_cast<uint16_t>(header_size));
  Put<uint32_t>(&out, 96, static_cast<uint32_t>(offset_to_points));
  Put<uint32_t>(&out, 100, 1);
  out[104] = static_cast<char>(s.format | s.format_byte_flags);
  Put<uint16_t>(&out, 105, static_cast<uint16_t>(record));
  const uint64_t n = s.points.size();
  const bool legacy_allowed = s.format <= 5;
  Put<uint32_t>(&out, 107,
                static_cast<uint32_t>(s.legacy_count >= 0 ? s.legacy_count
                                      : legacy_allowed    ? n
                                                          : 0));
  for (int a = 0; a < 3; ++a) {
    Put<double>(&out, 131 + 8 * a, s.scale[a]);
    Put<double>(&out, 155 + 8 * a, s.offset[a]);
  }
  if (s.minor >= 4) Put<uint64_t>(&out, 247, s.count64 >= 0 ? s.count64 : n);
  // One VLR: reserved u16, user id [16], record id u16, length u16, description [32].
  std::string vlr(54, '\0');
  std::memcpy(&vlr[2], "LASF_Projection", 15);
  Put<uint16_t>(&vlr, 18, 2112);
  Put<uint16_t>(&vlr, 20, static_cast<uint16_t>(vlr_payload.size()));
  out += vlr + vlr_payload;
  const size_t gps_at = s.format >= 6 ? 22 : 20;
  const bool has_gps = s.format == 1 || s.format == 3 || s.format >= 6;
  for (const LasPoint& p : s.points) {
    std::string rec(record, static_cast<char>(0xAB));  // extra bytes are 0xAB
    std::memset(&rec[0], 0, std::min<size_t>(record, StandardLength(s.format)));
    Put<int32_t>(&rec, 0, p.X);
    Put<int32_t>(&rec, 4, p.Y);
    Put<int32_t>(&rec, 8, p.Z);
    Put<uint16_t>(&rec, 12, p.intensity);
    rec[14] = 0x11;  // return number / count
    if (has_gps && record >= gps_at + 8) Put<double>(&rec, gps_at, p.gps);
    if (s.format == 2 || s.format == 3 || s.format == 7 || s.format == 8) {
      const size_t rgb_at = s.format == 2 ? 20 : s.format == 3 ? 28 : 30;
      if (record >= rgb_at + 6) {
        Put<uint16_t>(&rec, rgb_at, 0xFFFF);
        Put<uint16_t>(&rec, rgb_at + 2, 0x1234);
      }
    }
    out += rec.substr(0, record);
  }
  return out;
}

std::vector<LasPoint> RandomPoints(size_t n) {
  std::mt19937 rng(5);
  std::uniform_int_distribution<int32_t> coord(-2000000000, 2000000000);
  std::vector<LasPoint> pts;
  for (size_t i = 0; i < n; ++i) {
    pts.push_back({coord(rng), coord(rng), coord(rng) / 100, static_cast<uint16_t>(i * 13),
                   3.0e5 + i * 1e-6});
  }
  return pts;
}

struct LasCase {
  int minor;
  int format;
  int extra_bytes;
};

void PrintTo(const LasCase& c, std::ostream* os) {
  *os << "LAS 1." << c.minor << " format " << c.format << " extra bytes " << c.extra_bytes;
}

class LasRoundTrip : public ::testing::TestWithParam<LasCase> {};

TEST_P(LasRoundTrip, ReadsEveryPointExactly) {
  const LasCase& c = GetParam();
  TempDir tmp;
  LasSpec s;
  s.minor = c.minor;
  s.format = c.format;
  s.extra_bytes = c.extra_bytes;
  s.points = RandomPoints(1501);
  const std::string path = tmp.Path("map.las");
  WriteFile(path, MakeLas(s));

  const PointCloud cloud = ReadMap(path);
  const bool has_gps = c.format == 1 || c.format == 3 || c.format >= 6;
  ASSERT_EQ(cloud.size(), s.points.size());
  ASSERT_TRUE(cloud.has_intensity());
  ASSERT_EQ(cloud.timestamp.size(), has_gps ? s.points.size() : 0u);
  for (size_t i = 0; i < s.points.size(); ++i) {
    const LasPoint& p = s.points[i];
    ASSERT_EQ(cloud.positions[i].x(), p.X * s.scale[0] + s.offset[0]) << i;
    ASSERT_EQ(cloud.positions[i].y(), p.Y * s.scale[1] + s.offset[1]) << i;
    ASSERT_EQ(cloud.positions[i].z(), p.Z * s.scale[2] + s.offset[2]) << i;
    ASSERT_EQ(cloud.intensity[i], static_cast<float>(p.intensity)) << i;
    if (has_gps) {
      ASSERT_EQ(cloud.timestamp[i], p.gps) << i;
    }
  }

  std::unique_ptr<PointReader> reader = OpenPointReader(path, MapFormat::kLas);
  EXPECT_EQ(reader->header().point_count, s.points.size());
  EXPECT_EQ(reader->header().has_timestamp, has_gps);
  PointCloud streamed;
  const size_t sizes[] = {1, 5, 1000, 13};
  for (int call = 0; reader->ReadChunk(sizes[call % 4], &streamed) > 0; ++call) {
  }
  EXPECT_EQ(streamed.positions, cloud.positions);
  EXPECT_EQ(streamed.intensity, cloud.intensity);
  EXPECT_EQ(streamed.timestamp, cloud.timestamp);
}

std::string LasCaseName(const ::testing::TestParamInfo<LasCase>& info) {
  return "v1_" + std::to_string(info.param.minor) + "_format" + std::to_string(info.param.format) +
         (info.param.extra_bytes ? "_extra" + std::to_string(info.param.extra_bytes) : "");
}

INSTANTIATE_TEST_SUITE_P(Versions, LasRoundTrip,
                         ::testing::Values(LasCase{2, 0, 0}, LasCase{2, 1, 0}, LasCase{2, 2, 0},
                                           LasCase{2, 3, 0}, LasCase{2, 1, 5}, LasCase{3, 1, 0},
                                           LasCase{4, 1, 0}, LasCase{4, 6, 0}, LasCase{4, 6, 4},
                                           LasCase{4, 7, 0}, LasCase{4, 7, 9}, LasCase{4, 8, 0}),
                         LasCaseName);

TEST(LasReader, Las14UsesThe64BitCountAndAcceptsAgreeingLegacyCount) {
  TempDir tmp;
  LasSpec s;
  s.minor = 4;
  s.format = 1;
  s.points = RandomPoints(10);
  s.legacy_count = 10;
  const std::string path = tmp.Path("a.las");
  WriteFile(path, MakeLas(s));
  EXPECT_EQ(ReadMap(path).size(), 10u);
  // Legacy count 0, 64-bit count set (what format 6+ writers do).
  s.legacy_count = 0;
  WriteFile(path, MakeLas(s));
  EXPECT_EQ(ReadMap(path).size(), 10u);
  // Disagreement is an error.
  s.legacy_count = 9;
  WriteFile(path, MakeLas(s));
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "legacy point count 9", "10"});
}

TEST(LasReader, EmptyFile) {
  TempDir tmp;
  LasSpec s;
  const std::string path = tmp.Path("empty.las");
  WriteFile(path, MakeLas(s));
  EXPECT_EQ(ReadMap(path).size(), 0u);
}

// --- Malformed files. ---

TEST(LasReaderErrors, BadMagic) {
  TempDir tmp;
  std::string content = MakeLas(LasSpec());
  std::memcpy(&content[0], "LASX", 4);
  const std::string path = tmp.Path("magic.las");
  WriteFile(path, content);
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "bad magic 'LASX'", "LASF"});
  WriteFile(path, "LA");
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "bad magic"});
}

TEST(LasReaderErrors, LazCompressionBit) {
  TempDir tmp;
  LasSpec s;
  s.format = 3;
  s.format_byte_flags = 0x80;
  s.points = RandomPoints(3);
  const std::string path = tmp.Path("map.las");
  WriteFile(path, MakeLas(s));
  ExpectErrorStartsWith([&] { ReadMap(path); },
                        {path, "LAZ compressed data is not supported", "0x83"});
}

TEST(LasReaderErrors, TruncatedBodyNamesExpectedAndActualBytes) {
  TempDir tmp;
  LasSpec s;
  s.format = 1;
  s.points = RandomPoints(100);
  std::string content = MakeLas(s);
  const size_t offset = 227 + 54 + 24;
  ASSERT_EQ(content.size(), offset + 100 * 28);
  content.resize(content.size() - 28 * 10 - 3);
  const std::string path = tmp.Path("short.las");
  WriteFile(path, content);
  ExpectErrorStartsWith([&] { OpenLasReader(path); },
                        {path, "truncated", "expected " + std::to_string(offset + 2800) + " bytes",
                         "100 points x 28 bytes", "the file has " + std::to_string(content.size()),
                         "data ends at byte " + std::to_string(content.size()), "inside point 89"});
  // A header count beyond the body in LAS 1.4 (64-bit count).
  LasSpec s14;
  s14.minor = 4;
  s14.format = 6;
  s14.points = RandomPoints(5);
  s14.count64 = 5000000000LL;
  WriteFile(path, MakeLas(s14));
  ExpectErrorStartsWith([&] { ReadMap(path); },
                        {path, "truncated", "5000000000 points x 30 bytes"});
  // Header itself cut short.
  WriteFile(path, MakeLas(s14).substr(0, 300));
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "truncated", "375", "byte 300"});
}

TEST(LasReaderErrors, RecordLengthTooShortForFormat) {
  TempDir tmp;
  LasSpec s;
  s.minor = 4;
  s.format = 7;
  s.record_length = 30;
  s.points = RandomPoints(2);
  const std::string path = tmp.Path("rec.las");
  WriteFile(path, MakeLas(s));
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "record length 30", "36", "format 7"});
}

TEST(LasReaderErrors, ScaleFactorsAndVersion) {
  TempDir tmp;
  const std::string path = tmp.Path("scale.las");
  LasSpec s;
  s.points = RandomPoints(2);
  s.scale[1] = 0;
  WriteFile(path, MakeLas(s));
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "y scale factor is 0"});
  s.scale[1] = 0.01;
  s.scale[2] = std::numeric_limits<double>::quiet_NaN();
  WriteFile(path, MakeLas(s));
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "z scale factor is nan"});
  s.scale[2] = 0.01;
  s.offset[0] = std::numeric_limits<double>::infinity();
  WriteFile(path, MakeLas(s));
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "x offset is inf"});

  std::string content = MakeLas(LasSpec());
  content[24] = 2;
  WriteFile(path, content);
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "unsupported LAS version 2.2"});
  content = MakeLas(LasSpec());
  content[104] = 11;
  WriteFile(path, content);
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "point data format 11"});
  // A 1.4 file whose header size field says 227.
  LasSpec s14;
  s14.minor = 4;
  content = MakeLas(s14);
  Put<uint16_t>(&content, 94, 227);
  WriteFile(path, content);
  ExpectErrorStartsWith([&] { ReadMap(path); }, {path, "header size is 227", "375"});
}

}  // namespace
}  // namespace limner
