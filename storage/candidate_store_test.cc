// Candidate blocks per (tile, image): incremental merges equal the engine's
// merge over the whole map in every mode, re-merging needs only the stored
// candidates, and a provenance lookup returns every candidate of a point.
#include "storage/candidate_store.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <random>

#include "engine/color/merge.h"
#include "engine/io/ply_io.h"
#include "storage/ingest.h"
#include "storage/tile_cache.h"
#include "storage/tile_store.h"
#include "tests/support/temp_dir.h"

namespace limner::storage {
namespace {

namespace fs = std::filesystem;

struct Fixture {
  testing::TempDir tmp{"limner_candidates"};
  std::string dir = tmp.path();
  uint32_t points = 0;
  std::unique_ptr<TileStore> store;
  Fixture() {
    std::mt19937 rng(2);
    std::uniform_real_distribution<double> u(0, 1);
    PointCloud c;
    for (int i = 0; i < 50000; ++i)
      c.positions.emplace_back(500000 + 60 * u(rng), 4e6 + 40 * u(rng), 3 * u(rng));
    WritePointCloudPly(dir + "/map.ply", c, true);
    IngestOptions o;
    o.tile_size_m = 16;
    IngestMap(dir + "/map.ply", dir + "/store", o);
    store = std::make_unique<TileStore>(dir + "/store");
    points = static_cast<uint32_t>(c.size());
  }
};

// What an image job yields: some points, each with one candidate.
CandidateList MakeImage(uint16_t image, uint32_t points, uint32_t seed, bool vary_reprojection) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(0, 1);
  CandidateList list;
  for (uint32_t p = 0; p < points; ++p) {
    if (u(rng) > 0.4f) continue;
    Candidate c{};
    c.point = p;
    c.image = image;
    c.flags = static_cast<uint8_t>(rng() % 4);
    for (int ch = 0; ch < 3; ++ch) c.rgb[ch] = static_cast<uint8_t>(rng() % 256);
    c.u = 320 * u(rng);
    c.v = 240 * u(rng);
    c.incidence_deg = 90 * u(rng);
    c.range_m = 1 + 40 * u(rng);
    c.reprojection_px = vary_reprojection ? u(rng) : 0.75f + image;
    // Coarse scores make ties, which the merge must break as the engine does.
    c.score = std::floor(u(rng) * 8) / 8;
    list.push_back(c);
  }
  // Jobs emit candidates in their own order, not by point.
  std::shuffle(list.begin(), list.end(), rng);
  return list;
}

void ExpectMergedEqualsEngine(const TileStore& store, const CandidateStore& cs, uint32_t points,
                              const std::vector<CandidateList>& images,
                              const CandidateMergeOptions& merge) {
  const MergedColors want = MergeCandidates(points, images, merge.gains, merge.mode);
  size_t colored = 0;
  for (const TileInfo& t : store.tiles()) {
    const TileData tile = store.ReadTile(t.id);
    const MergedTileColors got = cs.ReadMerged(t.id);
    ASSERT_EQ(got.size(), tile.size());
    for (size_t i = 0; i < tile.size(); ++i) {
      const uint32_t s = tile.source_index[i];
      ASSERT_EQ(got.image_id[i], want.image_id[s]) << MergeModeName(merge.mode) << " point " << s;
      ASSERT_EQ(got.rgb[i], want.rgb[s]) << MergeModeName(merge.mode) << " point " << s;
      ASSERT_EQ(got.score[i], want.score[s]);
      colored += got.image_id[i] >= 0;
    }
  }
  EXPECT_EQ(colored, want.colored);
}

TEST(CandidateStore, IncrementalMergeEqualsEngineInEveryMode) {
  Fixture f;
  TileCache cache(*f.store, size_t{64} << 20);
  CandidateStore cs(*f.store, &cache);
  std::vector<CandidateList> images = {MakeImage(0, f.points, 1, false),
                                       MakeImage(1, f.points, 2, true),
                                       MakeImage(2, f.points, 3, false)};
  CandidateMergeOptions merge;
  merge.gains = {1.0f, 1.2f, 0.9f};
  // Jobs finish out of order; after each, the merged colors are those of
  // the images finished so far.
  std::vector<CandidateList> so_far(3);
  for (uint16_t im : {uint16_t{2}, uint16_t{0}, uint16_t{1}}) {
    const AddImageResult r = cs.AddImage(im, images[im], merge);
    EXPECT_EQ(r.candidates, images[im].size());
    EXPECT_GT(r.tiles_touched, 1u);
    so_far[im] = images[im];
    ExpectMergedEqualsEngine(*f.store, cs, f.points, so_far, merge);
  }
  // A re-run of image 1 that saw only a few points replaces its old block
  // everywhere, including tiles it no longer touches.
  {
    CandidateList rerun;
    for (const Candidate& c : images[1])
      if (c.point < 50) rerun.push_back(c);
    cs.AddImage(1, rerun, merge);
    std::vector<CandidateList> now = images;
    now[1] = rerun;
    ExpectMergedEqualsEngine(*f.store, cs, f.points, now, merge);
    cs.AddImage(1, images[1], merge);
  }
  for (MergeMode mode : {MergeMode::kFirst, MergeMode::kMean, MergeMode::kReliability}) {
    merge.mode = mode;
    EXPECT_GT(cs.Remerge(merge), 0u);
    ExpectMergedEqualsEngine(*f.store, cs, f.points, images, merge);
  }
}

TEST(CandidateStore, ProvenanceReturnsEveryCandidateFast) {
  Fixture f;
  TileCache cache(*f.store, size_t{64} << 20);
  CandidateStore cs(*f.store, &cache);
  std::vector<CandidateList> images;
  CandidateMergeOptions merge;
  for (uint16_t im = 0; im < 4; ++im) {
    images.push_back(MakeImage(im, f.points, 10 + im, im == 3));
    cs.AddImage(im, images[im], merge);
  }
  const MergedColors want = MergeCandidates(f.points, images, {}, merge.mode);
  std::vector<std::vector<Candidate>> by_point(f.points);
  for (const CandidateList& l : images)
    for (const Candidate& c : l) by_point[c.point].push_back(c);
  std::mt19937 rng(7);
  std::vector<double> ms;
  for (int k = 0; k < 300; ++k) {
    const uint32_t s = rng() % f.points;
    const auto t0 = std::chrono::steady_clock::now();
    const Provenance p = cs.Lookup(s);
    ms.push_back(
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    ASSERT_EQ(p.source_index, s);
    ASSERT_EQ(p.candidates.size(), by_point[s].size()) << "point " << s;
    for (size_t j = 0; j < p.candidates.size(); ++j) {
      const Candidate& a = p.candidates[j];
      const Candidate& b = by_point[s][j];  // both in image order
      EXPECT_EQ(a.point, s);
      EXPECT_EQ(a.image, b.image);
      EXPECT_EQ(a.flags, b.flags);
      EXPECT_TRUE(std::equal(a.rgb, a.rgb + 3, b.rgb));
      EXPECT_EQ(a.u, b.u);
      EXPECT_EQ(a.v, b.v);
      EXPECT_NEAR(a.incidence_deg, b.incidence_deg, 0.005f);
      EXPECT_EQ(a.range_m, b.range_m);
      EXPECT_EQ(a.reprojection_px, b.reprojection_px);
      EXPECT_EQ(a.score, b.score);
    }
    EXPECT_EQ(p.chosen_image, want.image_id[s]);
    if (want.image_id[s] >= 0) {
      EXPECT_EQ(p.rgb, want.rgb[s]);
    }
    EXPECT_LT((p.position - f.store->tile(p.tile).origin).norm(), 16 * 1.8);
  }
  std::sort(ms.begin(), ms.end());
  std::printf("provenance lookup: median %.3f ms, p95 %.3f ms (warm)\n", ms[ms.size() / 2],
              ms[ms.size() * 95 / 100]);
  EXPECT_LT(ms[ms.size() / 2], 5.0);
}

}  // namespace
}  // namespace limner::storage
