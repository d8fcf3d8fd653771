// The store path (storage/coloring_session.h) against the engine's in-memory
// reference (ColorizeBundle) on a small synthetic bundle, and the streaming
// pieces it is built from: normalizers fed one image at a time, exposure
// pairs fed per tile, merged colors re-read in every mode, the candidate
// spill format, and a colored.ply written per tile.
#include "service/store_colorizer.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <random>

#include "engine/color/exposure.h"
#include "engine/color/scoring.h"
#include "engine/core/check.h"
#include "engine/io/bundle.h"
#include "engine/io/ply_io.h"
#include "engine/io/point_reader.h"
#include "engine/pipeline/report.h"
#include "engine/synth/synth.h"
#include "storage/candidate_spill.h"
#include "storage/tile_cache.h"
#include "storage/tile_store.h"
#include "tests/support/small_synth.h"
#include "tests/support/temp_dir.h"

namespace limner::service {
// The service layer is built on the tile store's types.
using namespace storage;  // NOLINT(build/namespaces)
namespace {

using limner::testing::TempDir;

namespace fs = std::filesystem;

Candidate RandomCandidate(std::mt19937& rng, uint32_t point, uint16_t image) {
  std::uniform_real_distribution<float> u(0, 1);
  Candidate c{};
  c.point = point;
  c.image = image;
  c.flags = u(rng) < 0.1f ? kCandidateAtDepthEdge : 0;
  for (auto& ch : c.rgb) ch = static_cast<uint8_t>(20 + 200 * u(rng));
  c.incidence_deg = 90 * u(rng);
  c.range_m = 50 * u(rng);
  c.reprojection_px = 3 * u(rng);
  return c;
}

TEST(NormalizerAccumulator, EqualsComputeNormalizersAcrossTheSubsampleStride) {
  // 9 M candidates: stride 2, so the stride phase must carry across lists of
  // odd sizes.
  std::mt19937 rng(7);
  std::vector<CandidateList> lists(5);
  const size_t sizes[] = {1'000'001, 3'333'333, 7, 2'666'660, 2'000'000};
  for (size_t i = 0; i < lists.size(); ++i) {
    lists[i].resize(sizes[i]);
    for (size_t k = 0; k < sizes[i]; ++k)
      lists[i][k] = RandomCandidate(rng, static_cast<uint32_t>(k), static_cast<uint16_t>(i));
  }
  const ScoreNormalizers whole = ComputeNormalizers(lists, ScoreOptions{});
  size_t total = 0;
  for (const auto& l : lists) total += l.size();
  NormalizerAccumulator acc(total);
  for (const auto& l : lists) acc.Add(l);
  const ScoreNormalizers streamed = acc.Finish(ScoreOptions{});
  EXPECT_EQ(whole.incidence95_deg, streamed.incidence95_deg);
  EXPECT_EQ(whole.range95_m, streamed.range95_m);
  EXPECT_EQ(whole.reprojection95_px, streamed.reprojection95_px);
  NormalizerAccumulator short_one(total);
  short_one.Add(lists[0]);
  EXPECT_THROW(short_one.Finish(ScoreOptions{}), limner::Error);
}

TEST(ExposurePairs, CapIsOrderIndependentAndANoOpBelowIt) {
  // Three images with gains 1, 1.2, 0.8 over shared points.
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> albedo(40, 180);
  const float gain[] = {1.0f, 1.2f, 0.8f};
  const size_t points = 5000;
  std::vector<std::vector<ExposureView>> per_point(points);
  for (size_t p = 0; p < points; ++p) {
    const float a = albedo(rng);
    for (uint16_t i = 0; i < 3; ++i)
      if ((p + i) % 4 != 0) per_point[p].push_back({i, std::log(a * gain[i])});
  }
  ExposureOptions o;
  auto solve = [&](size_t cap, bool reverse) {
    ExposureOptions oc = o;
    oc.max_pair_samples = cap;
    ExposurePairs a(3, oc), b(3, oc);
    for (size_t k = 0; k < points; ++k) {
      const size_t p = reverse ? points - 1 - k : k;
      (p % 2 ? a : b).AddPoint(static_cast<uint32_t>(p), per_point[p].data(), per_point[p].size());
    }
    a.Merge(std::move(b));
    return a.Solve();
  };
  const std::vector<float> full = solve(size_t{1} << 15, false);
  EXPECT_NEAR(full[1] / full[0], 1.2f, 1e-3);
  EXPECT_NEAR(full[2] / full[0], 0.8f, 1e-3);
  EXPECT_EQ(full, solve(size_t{1} << 15, true));
  // Capped at 100 samples a pair: the same 100 whatever the order.
  const std::vector<float> capped = solve(100, false);
  EXPECT_EQ(capped, solve(100, true));
  EXPECT_NEAR(capped[1] / capped[0], 1.2f, 1e-3);
}

TEST(CandidateSpill, RoundTripsResultAndCandidates) {
  TempDir tmp;
  ImageResult r;
  r.name = "img_0003.png";
  r.camera = "cam";
  r.status = ImageStatus::kRefined;
  r.world_from_camera.translation = Eigen::Vector3d(1.0 / 3, 2, 3);
  r.candidates = 2;
  CandidateList c(2);
  std::mt19937 rng(1);
  c[0] = RandomCandidate(rng, 5, 3);
  c[1] = RandomCandidate(rng, 9, 3);
  const std::string path = tmp.path() + "/img-3.cand";
  WriteCandidateSpill(path, r, c);
  ImageResult back;
  CandidateList cb;
  ReadCandidateSpill(path, &back, &cb);
  EXPECT_EQ(back.name, r.name);
  EXPECT_EQ(back.status, r.status);
  EXPECT_EQ(back.world_from_camera.translation, r.world_from_camera.translation);
  ASSERT_EQ(cb.size(), 2u);
  EXPECT_EQ(std::memcmp(cb.data(), c.data(), 2 * sizeof(Candidate)), 0);
  ImageResult only;
  ReadCandidateSpill(path, &only, nullptr);
  EXPECT_EQ(only.candidates, 2u);
  EXPECT_ANY_THROW(ReadCandidateSpill(tmp.path() + "/none.cand", &only, nullptr));
}

// Runs written one by one (a job's strips) read back as their stable sort by
// point, whole and in chunks of any size; ties go to the earlier run.
TEST(CandidateSpill, StreamedRunsReadBackInTheJobsOrder) {
  TempDir tmp;
  std::mt19937 rng(7);
  std::uniform_int_distribution<uint32_t> point(0, 5000);
  const std::string path = tmp.path() + "/img-1.cand";
  CandidateSpillWriter writer(path);
  CandidateList all;
  size_t runs = 0;
  for (size_t size : {3000u, 0u, 1u, 17000u, 500u}) {
    CandidateList run(size);
    for (Candidate& c : run) c = RandomCandidate(rng, point(rng), 1);
    std::stable_sort(run.begin(), run.end(),
                     [](const Candidate& a, const Candidate& b) { return a.point < b.point; });
    writer.sink()(&run);
    all.insert(all.end(), run.begin(), run.end());
    ++runs;
  }
  SortCandidateRuns(runs, &all);
  ImageResult r;
  r.name = "img_0001.png";
  r.candidates = all.size() - 1;
  EXPECT_ANY_THROW(writer.Commit(r));  // the count must match
  r.candidates = all.size();
  writer.Commit(r);

  ImageResult back;
  CandidateList whole;
  ReadCandidateSpill(path, &back, &whole);
  EXPECT_EQ(back.candidates, all.size());
  ASSERT_EQ(whole.size(), all.size());
  EXPECT_EQ(std::memcmp(whole.data(), all.data(), all.size() * sizeof(Candidate)), 0);
  for (size_t chunk_size : {1u, 7u, 16384u, 100000u}) {
    CandidateSpillReader reader(path);
    EXPECT_EQ(reader.size(), all.size());
    CandidateList chunk, joined;
    while (reader.ReadChunk(chunk_size, &chunk)) {
      EXPECT_LE(chunk.size(), chunk_size);
      joined.insert(joined.end(), chunk.begin(), chunk.end());
    }
    ASSERT_EQ(joined.size(), all.size()) << chunk_size;
    EXPECT_EQ(std::memcmp(joined.data(), all.data(), all.size() * sizeof(Candidate)), 0);
  }

  // Truncated anywhere: an error, never a short list.
  const auto bytes = fs::file_size(path);
  fs::resize_file(path, bytes - 3);
  EXPECT_ANY_THROW(ReadCandidateSpill(path, &back, &whole));
}

// Files of the first format (a daemon's runs from before v2) still read.
TEST(CandidateSpill, ReadsVersion1Files) {
  TempDir tmp;
  ImageResult r;
  r.name = "img_0002.png";
  r.candidates = 3;
  std::mt19937 rng(3);
  CandidateList c(3);
  for (uint32_t k = 0; k < 3; ++k) c[k] = RandomCandidate(rng, 10 - k, 2);  // any order
  const std::string path = tmp.path() + "/img-2.cand";
  {
    std::ofstream out(path, std::ios::binary);
    const std::string j = ImageResultToJson(r);
    const uint32_t jn = static_cast<uint32_t>(j.size());
    const uint64_t n = c.size();
    out.write("LMCAND1\0", 8);
    out.write(reinterpret_cast<const char*>(&jn), 4);
    out.write(j.data(), jn);
    out.write(reinterpret_cast<const char*>(&n), 8);
    out.write(reinterpret_cast<const char*>(c.data()), n * sizeof(Candidate));
  }
  ImageResult back;
  CandidateList cb;
  ReadCandidateSpill(path, &back, &cb);
  EXPECT_EQ(back.name, r.name);
  ASSERT_EQ(cb.size(), 3u);
  EXPECT_EQ(std::memcmp(cb.data(), c.data(), 3 * sizeof(Candidate)), 0);
}

// One small bundle for the comparisons below (made once: synth takes seconds).
class StoreVsMemory : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new TempDir();
    limner::testing::WriteSmallSynthBundle(dir_->path() + "/bundle", 150'000, 6, 40);
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  static TempDir* dir_;
};
TempDir* StoreVsMemory::dir_ = nullptr;

struct StoreRun {
  std::vector<ImageResult> images;
  ColoringSummary summary;
  ColoredCloud cloud;
};

StoreRun RunStore(const Bundle& bundle, const std::string& store_dir,
                  const ColorizeOptions& options, size_t finish_chunk = 0) {
  PrepareStoreOptions po;
  po.ingest.tile_size_m = 8;  // many tiles, so scenes and points span several
  PrepareColoringStore(bundle.map_path, store_dir, options, po);
  StoreColorizer session(store_dir, options, 8);  // a cache far below the map
  if (finish_chunk > 0) session.set_finish_chunk(finish_chunk);
  StoreRun run;
  std::vector<CandidateList> spilled(bundle.images.size());
  for (size_t i = 0; i < bundle.images.size(); ++i) {
    const BundleImage& im = bundle.images[i];
    run.images.push_back(session.RunImage(im, bundle.cameras.at(im.camera), i, &spilled[i]));
  }
  run.summary = session.Finish(&run.images, InMemoryLoader(&spilled));
  session.WriteColoredPly(store_dir + "/colored.ply");
  run.cloud = ReadColoredPly(store_dir + "/colored.ply");
  return run;
}

TEST_F(StoreVsMemory, SameColorsAsColorizeBundle) {
  const Bundle bundle = LoadBundle(dir_->path() + "/bundle");
  const PointCloud map = ReadMap(bundle.map_path);
  ColorizeOptions options;
  // Refinement is chaotic in the last float bits (a near-equal optimum can
  // flip), so the per-image stage is compared at the coarse poses.
  options.refine = false;
  const ColorizeResult mem = ColorizeBundle(bundle, map, options);
  const StoreRun st = RunStore(bundle, dir_->path() + "/store", options);

  ASSERT_EQ(st.cloud.size(), map.size());
  // Incidence angles come from normals fitted on tile-relative floats.
  EXPECT_NEAR(st.summary.normalizers.incidence95_deg, mem.normalizers.incidence95_deg, 1e-2);
  EXPECT_NEAR(st.summary.normalizers.range95_m, mem.normalizers.range95_m, 1e-4);
  EXPECT_EQ(st.summary.normalizers.reprojection95_px, mem.normalizers.reprojection95_px);
  size_t candidates_mem = 0, candidates_store = 0;
  for (size_t i = 0; i < bundle.images.size(); ++i) {
    EXPECT_EQ(st.images[i].status, mem.images[i].status);
    candidates_mem += mem.images[i].candidates;
    candidates_store += st.images[i].candidates;
    EXPECT_NEAR(st.images[i].exposure_gain, mem.images[i].exposure_gain, 1e-3) << i;
  }
  EXPECT_NEAR(double(candidates_store), double(candidates_mem), 1e-3 * candidates_mem);

  // Points in source_index order, positions within the tiles' float precision.
  size_t colored_either = 0, identical = 0, set_differs = 0;
  double error_sum = 0;
  for (size_t p = 0; p < map.size(); ++p) {
    ASSERT_EQ(st.cloud.source_index[p], p);
    ASSERT_LT((st.cloud.positions[p] - map.positions[p]).norm(), 1e-5);
    const bool cm = mem.merged.image_id[p] >= 0, cs = st.cloud.image_id[p] >= 0;
    set_differs += cm != cs;
    if (!cm && !cs) continue;
    ++colored_either;
    const bool same =
        mem.merged.rgb[p] == st.cloud.rgb[p] && mem.merged.image_id[p] == st.cloud.image_id[p];
    identical += same;
    for (int ch = 0; ch < 3; ++ch)
      error_sum += std::abs(int(mem.merged.rgb[p][ch]) - int(st.cloud.rgb[p][ch]));
  }
  const double fraction = double(identical) / colored_either;
  std::printf(
      "store vs memory: %zu colored, %.5f identical (rgb and image), %zu colored in "
      "one only, mean |rgb difference| %.5f\n",
      colored_either, fraction, set_differs, error_sum / (3.0 * colored_either));
  EXPECT_GT(colored_either, 20000u);
  // Measured: 0.9998 identical on this bundle; the rest are candidates at a
  // z-buffer or frustum boundary that one path's float rounding flips.
  EXPECT_GE(fraction, 0.999);
  EXPECT_LE(set_differs, colored_either / 1000);
  EXPECT_LT(error_sum / (3.0 * colored_either), 0.05);
  EXPECT_EQ(st.summary.colored,
            size_t(std::count_if(st.cloud.image_id.begin(), st.cloud.image_id.end(),
                                 [](int32_t id) { return id >= 0; })));
}

TEST_F(StoreVsMemory, ColoringInStripsGivesTheWholeImageCandidates) {
  // A bound far below the scenes forces every image into strips.
  const Bundle bundle = LoadBundle(dir_->path() + "/bundle");
  const PointCloud map = ReadMap(bundle.map_path);
  ColorizeOptions whole;
  whole.refine = false;
  whole.max_scene_points = 0;
  ColorizeOptions strips = whole;
  strips.max_scene_points = 5000;
  const PreparedSession session = PrepareSession(map, whole);
  size_t total = 0, same = 0, flips = 0;
  for (size_t i = 0; i < bundle.images.size(); ++i) {
    const BundleImage& im = bundle.images[i];
    CandidateList a, b;
    RunImageJob(session, im, bundle.cameras.at(im.camera), i, whole, &a);
    const ImageResult rb = RunImageJob(session, im, bundle.cameras.at(im.camera), i, strips, &b);
    EXPECT_GT(rb.scene_points, a.size());  // strips overlap
    total += a.size();
    size_t j = 0;
    for (const Candidate& c : a) {
      while (j < b.size() && b[j].point < c.point) ++j, ++flips;
      if (j < b.size() && b[j].point == c.point) {
        same += std::memcmp(c.rgb, b[j].rgb, 3) == 0 && c.flags == b[j].flags &&
                std::abs(c.v - b[j].v) < 1e-3f && c.u == b[j].u;
        ++j;
      } else {
        ++flips;
      }
    }
    flips += b.size() - j;
  }
  std::printf("strips vs whole image: %zu candidates, %zu identical, %zu in one only\n", total,
              same, flips);
  EXPECT_GT(total, 20000u);
  EXPECT_GE(same, total - total / 2000);
  EXPECT_LE(flips, total / 2000);
}

// A job streaming its strips into a spill gives, read back, the very list
// the job returns in memory (the CLI and the daemon spill that way).
TEST_F(StoreVsMemory, StreamedJobSpillEqualsTheJobsList) {
  const Bundle bundle = LoadBundle(dir_->path() + "/bundle");
  const PointCloud map = ReadMap(bundle.map_path);
  for (size_t bound : {size_t{0}, size_t{5000}}) {  // one pass; strips
    ColorizeOptions options;
    options.refine = false;
    options.max_scene_points = bound;
    const PreparedSession session = PrepareSession(map, options);
    const InMemorySceneSource scenes(session.geometry,
                                     map.intensity.empty() ? nullptr : &map.intensity);
    for (size_t i = 0; i < bundle.images.size(); i += 2) {
      const BundleImage& im = bundle.images[i];
      CandidateList a;
      const ImageResult ra = RunImageJob(scenes, im, bundle.cameras.at(im.camera), i, options, &a);
      const std::string path = dir_->path() + "/streamed.cand";
      CandidateSpillWriter writer(path);
      const ImageResult rb =
          RunImageJob(scenes, im, bundle.cameras.at(im.camera), i, options, writer.sink());
      writer.Commit(rb);
      EXPECT_EQ(ra.candidates, a.size());
      EXPECT_EQ(rb.candidates, a.size());
      EXPECT_EQ(rb.scene_points, ra.scene_points);
      ImageResult back;
      CandidateList b;
      ReadCandidateSpill(path, &back, &b);
      ASSERT_EQ(b.size(), a.size()) << "image " << i << " bound " << bound;
      // Field by field: the struct's padding (and the unscored score) are
      // not initialized, so the bytes of two runs may differ there.
      size_t same = 0;
      for (size_t k = 0; k < a.size(); ++k)
        same += a[k].point == b[k].point && a[k].image == b[k].image && a[k].flags == b[k].flags &&
                std::memcmp(a[k].rgb, b[k].rgb, 3) == 0 && a[k].u == b[k].u && a[k].v == b[k].v &&
                a[k].incidence_deg == b[k].incidence_deg && a[k].range_m == b[k].range_m &&
                a[k].reprojection_px == b[k].reprojection_px;
      EXPECT_EQ(same, a.size()) << "image " << i << " bound " << bound;
    }
  }
}

std::string FileBytes(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), {});
}

// Finish holds one chunk of an image's candidates at a time; the blocks it
// writes, and so the colors, must not depend on the chunk size.
TEST_F(StoreVsMemory, FinishInChunksWritesTheSameBlocksAndColors) {
  const Bundle bundle = LoadBundle(dir_->path() + "/bundle");
  ColorizeOptions options;
  options.refine = false;
  const std::string whole = dir_->path() + "/store_whole", chunked = dir_->path() + "/store_chunks";
  const StoreRun a = RunStore(bundle, whole, options);
  const StoreRun b = RunStore(bundle, chunked, options, 997);
  EXPECT_EQ(FileBytes(whole + "/colored.ply"), FileBytes(chunked + "/colored.ply"));
  size_t blocks = 0, chunked_tiles = 0;
  for (const auto& e : fs::recursive_directory_iterator(whole + "/candidates")) {
    if (!e.is_regular_file()) continue;
    const std::string rel = fs::relative(e.path(), whole).string();
    ASSERT_TRUE(fs::exists(chunked + "/" + rel)) << rel;
    ASSERT_EQ(FileBytes(e.path().string()), FileBytes(chunked + "/" + rel)) << rel;
    ++blocks;
    chunked_tiles += fs::file_size(e.path()) > 997 * 26;  // spans several chunks
  }
  EXPECT_GT(blocks, 10u);
  EXPECT_GT(chunked_tiles, 0u) << "no block needed more than one chunk";
  for (size_t i = 0; i < a.images.size(); ++i) {
    EXPECT_EQ(a.images[i].points_colored, b.images[i].points_colored);
    EXPECT_EQ(a.images[i].exposure_gain, b.images[i].exposure_gain);
  }
}

TEST_F(StoreVsMemory, MergedTilesReadInEveryModeEqualARemerge) {
  const Bundle bundle = LoadBundle(dir_->path() + "/bundle");
  ColorizeOptions options;
  options.refine = false;
  const std::string store_dir = dir_->path() + "/store_modes";
  const StoreRun st = RunStore(bundle, store_dir, options);
  TileStore store(store_dir);
  TileCache cache(store, size_t{16} << 20);
  CandidateStore cs(store, &cache);
  for (MergeMode mode : {MergeMode::kFirst, MergeMode::kMean, MergeMode::kReliability}) {
    // What ReadMerged(tile, mode) answers without a re-merge...
    std::vector<MergedTileColors> live;
    for (const TileInfo& t : store.tiles()) live.push_back(cs.ReadMerged(t.id, mode));
    // ...equals the stored colors after a full re-merge in that mode.
    CandidateStore writer(store, &cache);
    CandidateMergeOptions m;
    m.mode = mode;
    m.gains = st.summary.gains;
    writer.Remerge(m);
    CandidateStore reader(store, &cache);
    size_t colored = 0;
    for (const TileInfo& t : store.tiles()) {
      const MergedTileColors stored = reader.ReadMerged(t.id);
      ASSERT_EQ(stored.rgb, live[t.id].rgb) << MergeModeName(mode) << " tile " << t.id;
      ASSERT_EQ(stored.image_id, live[t.id].image_id);
      for (int32_t id : stored.image_id) colored += id >= 0;
    }
    EXPECT_EQ(colored, st.summary.colored) << MergeModeName(mode);
  }
}

TEST_F(StoreVsMemory, PrepareIsIdempotentAndResumesNormals) {
  const Bundle bundle = LoadBundle(dir_->path() + "/bundle");
  const std::string store_dir = dir_->path() + "/store_prepare";
  ColorizeOptions options;
  PrepareStoreOptions po;
  const PrepareStoreResult first = PrepareColoringStore(bundle.map_path, store_dir, options, po);
  EXPECT_TRUE(first.ingested);
  EXPECT_GT(first.normal_tiles, 0u);
  const PrepareStoreResult again = PrepareColoringStore(bundle.map_path, store_dir, options, po);
  EXPECT_FALSE(again.ingested);
  EXPECT_EQ(again.normal_tiles, 0u);
  // A store killed during the normals stage: some files gone, no marker.
  fs::remove(store_dir + "/normals/complete");
  fs::remove(store_dir + "/normals/0.bin");
  fs::remove(store_dir + "/normals/1.bin");
  const PrepareStoreResult resumed = PrepareColoringStore(bundle.map_path, store_dir, options, po);
  EXPECT_FALSE(resumed.ingested);
  EXPECT_EQ(resumed.normal_tiles, 2u);
  // Other normal options recompute every tile.
  options.normals.neighbors = 10;
  const PrepareStoreResult other = PrepareColoringStore(bundle.map_path, store_dir, options, po);
  EXPECT_EQ(other.normal_tiles, first.normal_tiles);
}

}  // namespace
}  // namespace limner::service
