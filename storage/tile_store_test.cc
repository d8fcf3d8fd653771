// The out-of-core tile store: ingest of every map format and back, UTM
// precision, frustum queries against the engine's ExtractScene, the tile
// cache bound, normals with halo, the LOD octree, and kill -9 during ingest.
#include "storage/tile_store.h"

#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <random>
#include <set>
#include <thread>

#include "engine/color/scene.h"
#include "engine/color/surface_geometry.h"
#include "engine/core/check.h"
#include "engine/io/ply_io.h"
#include "engine/io/point_reader.h"
#include "storage/ingest.h"
#include "storage/lod.h"
#include "storage/spatial_index.h"
#include "storage/tile_cache.h"
#include "storage/tile_normals.h"
#include "tests/support/temp_dir.h"

namespace limner::storage {
namespace {

using limner::testing::TempDir;

namespace fs = std::filesystem;

// A small street: ground, two facades and a few boxes, so tiles hold
// points at several heights and normals are well defined.
PointCloud MakeStreet(size_t n, const Eigen::Vector3d& offset, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  PointCloud c;
  for (size_t i = 0; i < n; ++i) {
    const double a = u(rng), b = u(rng), kind = u(rng);
    Eigen::Vector3d p;
    if (kind < 0.6) {
      p = {a * 80, b * 30, 0.01 * std::sin(a * 40)};  // ground
    } else if (kind < 0.8) {
      p = {a * 80, 0.0, b * 12};  // facade
    } else if (kind < 0.95) {
      p = {a * 80, 30.0, b * 9};  // facade
    } else {
      p = {20 + 2 * a, 12 + 2 * b, 1.5};  // box top
    }
    // Millimetre grid: the PLY/PCD/LAS fixtures then carry exact values.
    p = (p * 1000).array().round() / 1000;
    c.positions.push_back(p + offset);
    c.intensity.push_back(static_cast<float>(std::floor(u(rng) * 1000)));
  }
  return c;
}

void WritePlyAscii(const std::string& path, const PointCloud& c) {
  std::ofstream out(path);
  out << "ply\nformat ascii 1.0\nelement vertex " << c.size()
      << "\nproperty double x\nproperty double y\nproperty double z\nproperty float "
         "intensity\nend_header\n";
  char line[160];
  for (size_t i = 0; i < c.size(); ++i) {
    std::snprintf(line, sizeof(line), "%.17g %.17g %.17g %.9g\n", c.positions[i].x(),
                  c.positions[i].y(), c.positions[i].z(), c.intensity[i]);
    out << line;
  }
}

void WritePcdAscii(const std::string& path, const PointCloud& c) {
  std::ofstream out(path);
  out << "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 8 8 8 4\nTYPE F F F F\n"
         "COUNT 1 1 1 1\nWIDTH "
      << c.size() << "\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS " << c.size() << "\nDATA ascii\n";
  char line[160];
  for (size_t i = 0; i < c.size(); ++i) {
    std::snprintf(line, sizeof(line), "%.17g %.17g %.17g %.9g\n", c.positions[i].x(),
                  c.positions[i].y(), c.positions[i].z(), c.intensity[i]);
    out << line;
  }
}

template <typename T>
void Put(std::string* s, size_t at, T v) {
  if (s->size() < at + sizeof(T)) s->resize(at + sizeof(T), '\0');
  std::memcpy(&(*s)[at], &v, sizeof(T));
}

// LAS 1.2, point format 1, mm scale: the millimetre grid is exact.
void WriteLas(const std::string& path, const PointCloud& c, const Eigen::Vector3d& offset) {
  std::string out(227, '\0');
  std::memcpy(&out[0], "LASF", 4);
  out[24] = 1;
  out[25] = 2;
  Put<uint16_t>(&out, 94, 227);
  Put<uint32_t>(&out, 96, 227);
  out[104] = 1;
  Put<uint16_t>(&out, 105, 28);
  Put<uint32_t>(&out, 107, static_cast<uint32_t>(c.size()));
  for (int a = 0; a < 3; ++a) {
    Put<double>(&out, 131 + 8 * a, 0.001);
    Put<double>(&out, 155 + 8 * a, offset[a]);
  }
  for (size_t i = 0; i < c.size(); ++i) {
    std::string rec(28, '\0');
    for (int a = 0; a < 3; ++a)
      Put<int32_t>(&rec, 4 * a,
                   static_cast<int32_t>(std::llround((c.positions[i][a] - offset[a]) * 1000)));
    Put<uint16_t>(&rec, 12, static_cast<uint16_t>(c.intensity[i]));
    rec[14] = 0x11;
    out += rec;
  }
  std::ofstream f(path, std::ios::binary);
  f.write(out.data(), static_cast<std::streamsize>(out.size()));
}

// Every source_index once, at its original position (to the float precision
// of a tile-relative offset) with its intensity; catalog and point map agree.
void ExpectStoreHolds(const TileStore& store, const PointCloud& expect, double tol) {
  ASSERT_EQ(store.point_count(), expect.size());
  std::vector<int> seen(expect.size(), 0);
  double max_err = 0;
  uint64_t total = 0;
  for (const TileInfo& info : store.tiles()) {
    const TileData t = store.ReadTile(info.id);
    total += t.size();
    EXPECT_EQ(t.origin, info.origin);
    for (size_t i = 0; i < t.size(); ++i) {
      const uint32_t s = t.source_index[i];
      ASSERT_LT(s, expect.size());
      ++seen[s];
      if (i > 0) {
        EXPECT_LT(t.source_index[i - 1], s) << "tile points keep file order";
      }
      const Eigen::Vector3d w = t.World(i);
      max_err = std::max(max_err, (w - expect.positions[s]).cwiseAbs().maxCoeff());
      // Relative coordinates stay within the tile, where float is fine.
      EXPECT_LE(t.positions[i].cwiseAbs().maxCoeff(), store.tile_size() * (1 + 1e-6));
      EXPECT_EQ(store.KeyOf(expect.positions[s]), info.key);
      EXPECT_TRUE(info.bounds.contains(expect.positions[s]));
      ASSERT_EQ(t.intensity.size(), t.size());
      EXPECT_EQ(t.intensity[i], expect.intensity[s]);
      EXPECT_EQ(store.TileOf(s), info.id);
    }
  }
  EXPECT_EQ(total, expect.size());
  for (size_t s = 0; s < seen.size(); ++s) ASSERT_EQ(seen[s], 1) << "source_index " << s;
  EXPECT_LT(max_err, tol);
  // Locate() finds a point by source_index alone.
  for (uint32_t s : {uint32_t{0}, static_cast<uint32_t>(expect.size() / 2),
                     static_cast<uint32_t>(expect.size() - 1)}) {
    const PointLocation loc = store.Locate(s);
    EXPECT_EQ(store.ReadTile(loc.tile).source_index[loc.index], s);
  }
}

IngestOptions SmallOptions() {
  IngestOptions o;
  o.tile_size_m = 16;
  o.chunk_points = 5000;  // many chunks
  o.buffer_mb = 1;        // forces spills
  o.threads = 2;
  o.lod.target_node_points = 400;  // small tiles still get levels below the tile
  return o;
}

enum class Fixture { kPlyBinary, kPlyAscii, kPcdAscii, kLas };

class IngestFormats : public ::testing::TestWithParam<Fixture> {};

TEST_P(IngestFormats, TilesGiveBackEveryPoint) {
  TempDir tmp;
  const Eigen::Vector3d offset(500000.0, 4000000.0, 120.0);  // UTM-sized
  const PointCloud cloud = MakeStreet(60000, offset, 3);
  std::string path;
  switch (GetParam()) {
    case Fixture::kPlyBinary:
      path = tmp / "map.ply";
      WritePointCloudPly(path, cloud, /*double_precision=*/true);
      break;
    case Fixture::kPlyAscii:
      path = tmp / "map.ply";
      WritePlyAscii(path, cloud);
      break;
    case Fixture::kPcdAscii:
      path = tmp / "map.pcd";
      WritePcdAscii(path, cloud);
      break;
    case Fixture::kLas:
      path = tmp / "map.las";
      WriteLas(path, cloud, offset);
      break;
  }
  const IngestResult r = IngestMap(path, tmp / "store", SmallOptions());
  EXPECT_EQ(r.points, cloud.size());
  EXPECT_GT(r.tiles, 10u);
  EXPECT_GT(r.spilled_bytes, 0u) << "the 1 MB buffer bound must have forced spills";
  EXPECT_FALSE(fs::exists(tmp / "store/spill"));
  TileStore store(tmp / "store");
  EXPECT_EQ(store.tiles().size(), r.tiles);
  // Sub-millimetre at x = 500 km: the float offsets are tile-relative.
  ExpectStoreHolds(store, cloud, 1e-4);
}

INSTANTIATE_TEST_SUITE_P(AllFormats, IngestFormats,
                         ::testing::Values(Fixture::kPlyBinary, Fixture::kPlyAscii,
                                           Fixture::kPcdAscii, Fixture::kLas));

// A dense map is cut into nested finer tiles without a second read: the
// same points at bitwise the same world positions, the point map rewritten.
TEST(Ingest, SplitsDenseTilesIntoNestedOnes) {
  TempDir tmp;
  const Eigen::Vector3d offset(500000.0, 4000000.0, 120.0);
  const PointCloud cloud = MakeStreet(60000, offset, 3);
  const std::string path = tmp / "map.ply";
  WritePointCloudPly(path, cloud, /*double_precision=*/true);
  IngestOptions whole = SmallOptions();
  whole.max_tile_points = 0;
  const IngestResult a = IngestMap(path, tmp / "whole", whole);
  EXPECT_EQ(a.split_level, 0);
  IngestOptions split = SmallOptions();
  split.max_tile_points = a.max_tile_points / 6;
  const IngestResult b = IngestMap(path, tmp / "split", split);
  EXPECT_GE(b.split_level, 1);
  EXPECT_DOUBLE_EQ(b.tile_size_m, 16.0 / (1 << b.split_level));
  EXPECT_GT(b.tiles, a.tiles);
  EXPECT_LT(b.max_tile_points, a.max_tile_points);
  const TileStore sa(tmp / "whole"), sb(tmp / "split");
  EXPECT_DOUBLE_EQ(sb.tile_size(), b.tile_size_m);
  ExpectStoreHolds(sb, cloud, 1e-4);
  std::vector<Eigen::Vector3d> wa(cloud.size()), wb(cloud.size());
  for (const TileStore* st : {&sa, &sb})
    for (const TileInfo& info : st->tiles()) {
      const TileData t = st->ReadTile(info.id);
      for (size_t i = 0; i < t.size(); ++i) (st == &sa ? wa : wb)[t.source_index[i]] = t.World(i);
    }
  for (size_t i = 0; i < cloud.size(); ++i) ASSERT_EQ(wa[i], wb[i]) << "point " << i;
}

TEST(TileStore, UtmCoordinatesKeepMillimetres) {
  TempDir tmp;
  // Farther out than any UTM zone, with the exact doubles the reader returns.
  const PointCloud cloud = MakeStreet(20000, Eigen::Vector3d(799999.0, 9999000.0, 3000.0), 9);
  WritePointCloudPly(tmp / "map.ply", cloud, true);
  IngestMap(tmp / "map.ply", tmp / "store", SmallOptions());
  TileStore store(tmp / "store");
  const PointCloud read = ReadMap(tmp / "map.ply");
  double max_err = 0;
  for (const TileInfo& info : store.tiles()) {
    const TileData t = store.ReadTile(info.id);
    for (size_t i = 0; i < t.size(); ++i)
      max_err = std::max(max_err, (t.World(i) - read.positions[t.source_index[i]]).norm());
  }
  // A float of the absolute coordinate would be off by up to 0.5 m here.
  EXPECT_LT(max_err, 1e-3);
  EXPECT_LT(max_err, 1e-5) << "16 m tiles give float steps of ~1 um";
}

TEST(TileStore, RejectsIncompleteOrMissingStores) {
  TempDir tmp;
  EXPECT_THROW(TileStore{tmp / "nothing"}, Error);
  EXPECT_EQ(InspectStore(tmp / "nothing").state, "empty");
  // A bad input leaves no complete store behind.
  {
    std::ofstream(tmp / "bad.ply") << "ply\nformat ascii 1.0\nelement vertex 3\nproperty float "
                                      "x\nproperty float y\nproperty float z\nend_header\n1 2 3\n";
  }
  EXPECT_THROW(IngestMap(tmp / "bad.ply", tmp / "store", SmallOptions()), Error);
  EXPECT_FALSE(InspectStore(tmp / "store").complete);
  EXPECT_THROW(TileStore{tmp / "store"}, Error);
}

TEST(TileStore, DetectsACorruptTileFile) {
  TempDir tmp;
  WritePointCloudPly(tmp / "map.ply", MakeStreet(5000, Eigen::Vector3d::Zero(), 1));
  IngestMap(tmp / "map.ply", tmp / "store", SmallOptions());
  TileStore store(tmp / "store");
  const std::string file = tmp / ("store/" + store.tile(0).file);
  {
    std::fstream f(file, std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(100);
    f.put('\x5a');
  }
  EXPECT_THROW(store.ReadTile(0), Error);
}

TEST(IngestOptions, ValidatesUpFront) {
  IngestOptions o;
  o.tile_size_m = 0;
  EXPECT_THROW(o.Validate(), Error);
  o = IngestOptions();
  o.voxel_size_m = 100;  // larger than the tile
  EXPECT_THROW(o.Validate(), Error);
  o = IngestOptions();
  o.lod.grid = 100;  // not a power of two
  EXPECT_THROW(o.Validate(), Error);
}

// ---- spatial index, normals, scenes ----

Camera TestCamera() {
  Camera c;
  c.width = 640;
  c.height = 480;
  c.fx = c.fy = 420;
  c.cx = 319.5;
  c.cy = 239.5;
  c.dist = {-0.2, 0.05, 0.001, -0.001, 0, 0, 0, 0};
  c.Finalize();
  return c;
}

// Camera at `eye` looking horizontally along yaw (0 = world +x), pitched down.
Rigid3d LookFrom(const Eigen::Vector3d& eye, double yaw, double pitch) {
  Eigen::Matrix3d base;
  base.col(0) = Eigen::Vector3d(0, -1, 0);  // optical x: right
  base.col(1) = Eigen::Vector3d(0, 0, -1);  // optical y: down
  base.col(2) = Eigen::Vector3d(1, 0, 0);   // optical z: forward
  const Eigen::Matrix3d R = Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()).toRotationMatrix() *
                            Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitY()).toRotationMatrix() *
                            base;
  return Rigid3d(Eigen::Quaterniond(R), eye);
}

struct StoreFixture {
  TempDir tmp;
  PointCloud cloud;
  std::unique_ptr<TileStore> store;
  explicit StoreFixture(size_t n, const Eigen::Vector3d& offset = Eigen::Vector3d(500000, 4e6, 0)) {
    cloud = MakeStreet(n, offset, 11);
    WritePointCloudPly(tmp / "map.ply", cloud, true);
    IngestOptions o = SmallOptions();
    o.voxel_size_m = 0.5;
    IngestMap(tmp / "map.ply", tmp / "store", o);
    store = std::make_unique<TileStore>(tmp / "store");
  }
};

TEST(SpatialIndex, FrustumQueryIsCompleteAndTight) {
  StoreFixture f(80000);
  const Eigen::Vector3d offset(500000, 4e6, 0);
  SpatialIndex index(*f.store);
  EXPECT_GT(index.occupied_voxels(), 0u);
  EXPECT_TRUE(index.IsOccupied(f.cloud.positions[17]));
  EXPECT_EQ(index.TileAt(f.cloud.positions[17]), static_cast<int32_t>(f.store->TileOf(17)));
  const Camera cam = TestCamera();
  SurfaceGeometry g;  // positions only: ExtractScene's culling needs no normals
  g.origin = offset;
  for (const auto& p : f.cloud.positions) g.positions.push_back((p - offset).cast<float>());
  g.normals.assign(g.size(), Eigen::Vector3f::Zero());
  g.spacing.assign(g.size(), 0.f);
  std::mt19937 rng(4);
  std::uniform_real_distribution<double> u(0, 1);
  size_t checked = 0;
  for (int k = 0; k < 12; ++k) {
    const Rigid3d pose = LookFrom(offset + Eigen::Vector3d(10 + 60 * u(rng), 5 + 20 * u(rng), 1.5),
                                  6.283 * u(rng), 0.3 * u(rng));
    FrustumQuery q;
    q.min_range_m = 0.3;
    q.max_range_m = 5 + 40 * u(rng);
    SceneOptions so;
    so.min_range_m = q.min_range_m;
    so.max_range_m = q.max_range_m;
    Scene scene;
    ExtractScene(g, nullptr, 0, cam, pose, so, &scene);
    const FrustumResult r = index.QueryFrustum(cam, pose, q);
    const std::set<uint32_t> got(r.tiles.begin(), r.tiles.end());
    // Complete: every tile with a point in view is returned.
    for (uint32_t id : scene.point_ids) ASSERT_TRUE(got.count(f.store->TileOf(id))) << "pose " << k;
    // Tight: a returned tile has a point within a voxel diagonal of the view
    // (checked with a wider frustum and range).
    SceneOptions wide = so;
    const double slack = std::sqrt(3.0) * index.voxel_size();
    wide.max_range_m += slack;
    wide.min_range_m = 0;
    wide.frustum_margin_px = 420 * 0.1 + 420 * slack / 2;  // pad + a voxel at 2 m
    Scene wide_scene;
    ExtractScene(g, nullptr, 0, cam, pose, wide, &wide_scene);
    std::set<uint32_t> near;
    for (uint32_t id : wide_scene.point_ids) near.insert(f.store->TileOf(id));
    for (uint32_t t : got) EXPECT_TRUE(near.count(t)) << "tile " << t << " is nowhere near view";
    EXPECT_LT(got.size(), f.store->tiles().size()) << "a query should not return everything";
    checked += scene.size();
  }
  EXPECT_GT(checked, 1000u);
}

TEST(TileNormals, StoreSceneEqualsEngineScene) {
  StoreFixture f(60000);
  TileCache cache(*f.store, size_t{64} << 20);
  TileNormalOptions no;
  no.halo_m = 1.5;
  const TileNormalResult nr = EstimateTileNormals(*f.store, &cache, no);
  EXPECT_EQ(nr.points, f.cloud.size());
  EXPECT_GT(nr.halo_points, 0u);

  const SurfaceGeometry whole = EstimateSurfaceGeometry(f.cloud, no.normals);
  SpatialIndex index(*f.store);
  const Camera cam = TestCamera();
  const Eigen::Vector3d offset(500000, 4e6, 0);
  size_t compared = 0;
  for (int k = 0; k < 4; ++k) {
    const Rigid3d pose =
        LookFrom(offset + Eigen::Vector3d(15 + 15 * k, 8 + 3 * k, 1.6), 0.8 + 1.3 * k, 0.15);
    SceneOptions so;
    so.max_range_m = 30;
    Scene engine_scene;
    ExtractScene(whole, &f.cloud.intensity, 0, cam, pose, so, &engine_scene);

    FrustumQuery q;
    q.min_range_m = so.min_range_m;
    q.max_range_m = so.max_range_m;
    std::map<uint32_t, size_t> store_points;  // source_index -> index into store scene
    Scene store_scene;
    for (uint32_t id : index.QueryFrustum(cam, pose, q).tiles) {
      const SurfaceGeometry tg = ReadTileGeometry(*f.store, &cache, id);
      const auto tile = cache.Get(id);
      Scene part;
      ExtractScene(tg, &tile->intensity, 0, cam, pose, so, &part);
      for (uint32_t& pid : part.point_ids) pid = tile->source_index[pid];
      if (store_scene.point_ids.empty()) store_scene.origin = part.origin;
      // Rebase onto one origin, as a scene spanning tiles needs.
      const Eigen::Vector3f shift = (part.origin - store_scene.origin).cast<float>();
      for (auto& p : part.positions) p += shift;
      part.origin = store_scene.origin;
      store_scene.Append(part);
    }
    for (size_t i = 0; i < store_scene.size(); ++i) store_points[store_scene.point_ids[i]] = i;
    // Same points: only a point on the frustum's very edge may flip, as the
    // two paths round float positions from different origins.
    size_t missing = 0;
    for (size_t i = 0; i < engine_scene.size(); ++i) {
      auto it = store_points.find(engine_scene.point_ids[i]);
      if (it == store_points.end()) {
        ++missing;
        continue;
      }
      const size_t j = it->second;
      const Eigen::Vector3d pe = engine_scene.origin + engine_scene.positions[i].cast<double>();
      const Eigen::Vector3d ps = store_scene.origin + store_scene.positions[j].cast<double>();
      EXPECT_LT((pe - ps).norm(), 1e-4);
      EXPECT_EQ(engine_scene.intensity[i], store_scene.intensity[j]);
      // The halo makes tile-edge neighbourhoods whole.
      EXPECT_GT(std::abs(engine_scene.normals[i].dot(store_scene.normals[j])), 0.999f)
          << "point " << engine_scene.point_ids[i];
      EXPECT_NEAR(engine_scene.spacing[i], store_scene.spacing[j], 1e-4);
      ++compared;
    }
    EXPECT_LE(missing, engine_scene.size() / 1000 + 1);
    EXPECT_LE(store_scene.size(), engine_scene.size() + engine_scene.size() / 1000 + 1);
  }
  EXPECT_GT(compared, 1000u);
}

TEST(TileCache, RespectsItsBoundUnderConcurrency) {
  StoreFixture f(60000);
  size_t biggest = 0, total = 0;
  for (const TileInfo& t : f.store->tiles()) {
    const size_t b = f.store->ReadTile(t.id).bytes();
    biggest = std::max(biggest, b);
    total += b;
  }
  const size_t capacity = 3 * biggest;
  ASSERT_LT(capacity, total) << "the test needs more tiles than the cache holds";
  TileCache cache(*f.store, capacity);
  std::atomic<bool> over{false};
  std::atomic<uint64_t> gets{0};
  auto worker = [&](uint32_t seed) {
    std::mt19937 rng(seed);
    const uint32_t n = static_cast<uint32_t>(f.store->tiles().size());
    for (int k = 0; k < 400; ++k) {
      // Skewed: a few hot tiles, so there are hits as well as evictions.
      const uint32_t id = (rng() % 4 == 0) ? rng() % n : rng() % 2;
      const auto tile = cache.Get(id);
      ++gets;
      if (tile->id != id) over = true;
      if (cache.stats().bytes > capacity) over = true;
    }
  };
  std::thread a(worker, 1), b(worker, 2);
  a.join();
  b.join();
  EXPECT_FALSE(over);
  const TileCacheStats s = cache.stats();
  EXPECT_EQ(s.hits + s.misses, gets.load());
  EXPECT_GT(s.hits, s.misses);
  EXPECT_GT(s.evictions, 0u);
  EXPECT_LE(s.bytes, capacity);
  // A second Get of the most recent tile is a hit.
  cache.Get(0);
  const uint64_t hits = cache.stats().hits;
  cache.Get(0);
  EXPECT_EQ(cache.stats().hits, hits + 1);
}

TEST(Lod, EveryPointOnceAndNodesArePotreeSampled) {
  StoreFixture f(60000);
  LodHierarchy lod(f.store->dir());
  const LodGeometry& g = lod.geometry();
  EXPECT_GT(lod.nodes().size(), 1u);
  ASSERT_NE(lod.Find("0-0-0-0"), nullptr);
  EXPECT_EQ(lod.Find("0-0-0-0")->Key(), "0-0-0-0");
  std::vector<int> seen(f.cloud.size(), 0);
  std::map<uint32_t, TileData> tiles;
  for (const TileInfo& t : f.store->tiles()) tiles[t.id] = f.store->ReadTile(t.id);
  int max_depth = 0;
  for (const LodNode& node : lod.nodes()) {
    max_depth = std::max(max_depth, node.depth);
    if (node.depth > 0) {
      const LodNode* parent =
          lod.Find(std::to_string(node.depth - 1) + "-" + std::to_string(node.x / 2) + "-" +
                   std::to_string(node.y / 2) + "-" + std::to_string(node.z / 2));
      EXPECT_NE(parent, nullptr) << node.Key() << " has no parent";
    }
    const double size = g.NodeSize(node.depth);
    const Eigen::Vector3d lo = g.cube_origin + size * Eigen::Vector3d(node.x, node.y, node.z);
    std::set<std::tuple<int64_t, int64_t, int64_t>> cells;
    for (const PointRef& r : lod.ReadNode(node)) {
      const TileData& t = tiles.at(r.tile);
      ASSERT_LT(r.index, t.size());
      ++seen[t.source_index[r.index]];
      const Eigen::Vector3d p = t.World(r.index);
      EXPECT_TRUE(((p - lo).array() >= -1e-6).all() && ((p - lo).array() <= size + 1e-6).all())
          << node.Key();
      const Eigen::Vector3d c = (p - lo) / g.Spacing(node.depth);
      cells.insert({std::llround(std::floor(c.x())), std::llround(std::floor(c.y())),
                    std::llround(std::floor(c.z()))});
    }
    // Sampled nodes hold one point per cell; only leaves may hold more.
    const bool has_children =
        std::any_of(lod.nodes().begin(), lod.nodes().end(), [&](const LodNode& o) {
          return o.depth == node.depth + 1 && o.x / 2 == node.x && o.y / 2 == node.y &&
                 o.z / 2 == node.z;
        });
    if (has_children) {
      EXPECT_EQ(cells.size(), node.num_points) << node.Key();
    }
  }
  for (size_t s = 0; s < seen.size(); ++s) ASSERT_EQ(seen[s], 1) << "source_index " << s;
  EXPECT_GT(max_depth, g.tile_depth) << "dense tiles are subdivided below the tile level";
  EXPECT_NEAR(g.Spacing(0), g.cube_size / 128, 1e-12);
}

// ---- crash safety ----

TEST(TileStoreCrash, KillDuringIngestThenReopenAndRestart) {
  TempDir tmp;
  const PointCloud cloud = MakeStreet(400000, Eigen::Vector3d(500000, 4e6, 0), 21);
  WritePointCloudPly(tmp / "map.ply", cloud, true);
  const std::string dir = tmp / "store";
  IngestOptions o = SmallOptions();
  o.chunk_points = 20000;
  int killed_incomplete = 0;
  for (int attempt = 0; attempt < 4; ++attempt) {
    const pid_t pid = ::fork();
    ASSERT_GE(pid, 0);
    if (pid == 0) {
      try {
        IngestMap(tmp / "map.ply", dir, o);
      } catch (...) {
        ::_exit(3);
      }
      ::_exit(0);
    }
    // Kill at different phases: reading, spilling, writing tiles, committing.
    const auto start = std::chrono::steady_clock::now();
    while (!fs::exists(dir + "/tiles.sqlite") &&
           std::chrono::steady_clock::now() - start < std::chrono::seconds(20))
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    std::this_thread::sleep_for(std::chrono::milliseconds(30 + 120 * attempt));
    ::kill(pid, SIGKILL);
    int status = 0;
    ::waitpid(pid, &status, 0);
    const StoreStatus st = InspectStore(dir);
    if (WIFSIGNALED(status)) {
      // Killed: either it had committed, or it says so and refuses to open.
      if (!st.complete) {
        ++killed_incomplete;
        // "empty": killed between creating the catalog and its first commit
        // (a window a loaded machine hits); nothing was ingested yet.
        EXPECT_TRUE(st.state == "ingesting" || st.state == "empty") << st.state;
        EXPECT_THROW(TileStore{dir}, Error);
      } else {
        TileStore store(dir);
        ExpectStoreHolds(store, cloud, 1e-4);
      }
    } else {
      EXPECT_EQ(WEXITSTATUS(status), 0);
      EXPECT_TRUE(st.complete);
    }
    if (!st.complete) {
      const IngestResult r = IngestMap(tmp / "map.ply", dir, o);
      EXPECT_EQ(r.restarted_incomplete, st.state == "ingesting");
      TileStore store(dir);
      ExpectStoreHolds(store, cloud, 1e-4);
      // Nothing of the interrupted run is left over.
      EXPECT_FALSE(fs::exists(dir + "/spill"));
      for (const auto& e : fs::directory_iterator(dir + "/tiles"))
        EXPECT_EQ(e.path().extension(), ".tile") << e.path();
      fs::remove_all(dir);
    }
  }
  EXPECT_GT(killed_incomplete, 0) << "no kill landed mid-ingest; the map is too small";
}

}  // namespace
}  // namespace limner::storage
