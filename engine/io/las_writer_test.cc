// The colored-map LAS writer against the project's own LAS reader (positions)
// and the raw record layout (colors and the Extra Bytes provenance fields).
#include "engine/io/las_writer.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>

#include "engine/core/check.h"
#include "engine/io/las_io.h"
#include "engine/io/point_reader.h"

namespace limner {
namespace {

namespace fs = std::filesystem;

ColoredCloud UtmCloud(size_t n) {
  ColoredCloud c;
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> U(0, 1);
  for (size_t i = 0; i < n; ++i) {
    c.positions.emplace_back(500000.0 + 300 * U(rng), 4e6 + 200 * U(rng), 30 + 10 * U(rng));
    c.rgb.push_back({uint8_t(rng()), uint8_t(rng()), uint8_t(rng())});
    c.source_index.push_back(static_cast<uint32_t>(n - 1 - i));
    c.image_id.push_back(static_cast<int32_t>(i % 7) - 1);
    c.score.push_back(static_cast<float>(U(rng)));
  }
  return c;
}

TEST(LasWriter, RoundTripsPositionsColorsAndProvenance) {
  const fs::path path =
      fs::temp_directory_path() / ("limner_las_writer_" + std::to_string(getpid()) + ".las");
  const ColoredCloud cloud = UtmCloud(150000);  // more than one write block
  WriteColoredLas(path.string(), cloud);

  const PointCloud back = ReadMap(path.string(), MapFormat::kLas);
  ASSERT_EQ(back.size(), cloud.size());
  for (size_t i = 0; i < cloud.size(); ++i)
    ASSERT_LT((back.positions[i] - cloud.positions[i]).cwiseAbs().maxCoeff(), 0.0006) << i;

  std::ifstream in(path, std::ios::binary);
  std::vector<char> bytes((std::istreambuf_iterator<char>(in)), {});
  uint32_t offset;
  uint16_t record;
  std::memcpy(&offset, &bytes[96], 4);
  std::memcpy(&record, &bytes[105], 2);
  ASSERT_EQ(bytes[104], 7);  // point format
  ASSERT_EQ(record, 48);
  ASSERT_EQ(bytes.size(), offset + cloud.size() * record);
  for (size_t i : {size_t{0}, size_t{12345}, cloud.size() - 1}) {
    const char* r = &bytes[offset + i * record];
    uint16_t rgb[3];
    uint32_t source_index;
    int32_t image_id;
    float score;
    std::memcpy(rgb, r + 30, 6);
    std::memcpy(&source_index, r + 36, 4);
    std::memcpy(&image_id, r + 40, 4);
    std::memcpy(&score, r + 44, 4);
    for (int c = 0; c < 3; ++c) EXPECT_EQ(rgb[c], cloud.rgb[i][c] * 257);
    EXPECT_EQ(source_index, cloud.source_index[i]);
    EXPECT_EQ(image_id, cloud.image_id[i]);
    EXPECT_EQ(score, cloud.score[i]);
  }
  fs::remove(path);
}

TEST(LasWriter, RejectsExtentsBeyond32BitMillimetres) {
  ColoredCloud c = UtmCloud(2);
  c.positions[1].x() += 3e6;
  const fs::path path =
      fs::temp_directory_path() / ("limner_las_big_" + std::to_string(getpid()) + ".las");
  EXPECT_THROW(WriteColoredLas(path.string(), c), Error);
  EXPECT_FALSE(fs::exists(path));
}

}  // namespace
}  // namespace limner
