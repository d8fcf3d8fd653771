// Binary LOD nodes for viewers: every point of the map appears in exactly
// one node, positions relative to the node keep UTM-sized coordinates to a
// fraction of a millimetre, uncolored points come as gray with no image,
// and a colors update changes the versions (and the bytes) of the nodes
// over the touched tiles only. Coarse nodes built into node files are the
// same bytes as encoded on request, served without reading tiles, and
// replaced when colors change.
#include "storage/viewer/tile_server.h"

#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <map>
#include <random>
#include <set>
#include <thread>

#include "engine/io/ply_io.h"
#include "storage/candidate_store.h"
#include "storage/errors.h"
#include "storage/ingest.h"
#include "storage/lod.h"
#include "storage/tile_cache.h"
#include "storage/tile_store.h"
#include "tests/support/random_cloud.h"
#include "tests/support/temp_dir.h"

namespace limner::storage {
namespace {

namespace fs = std::filesystem;

struct Decoded {
  uint32_t n = 0, flags = 0, colored = 0;
  double origin[3] = {0, 0, 0}, scale = 0;
  std::vector<uint16_t> q, image;
  std::vector<uint8_t> rgb, score;
  std::vector<uint32_t> index;
};

size_t Pad4(size_t n) { return (n + 3) & ~size_t{3}; }

Decoded Decode(const std::string& b) {
  Decoded d;
  EXPECT_EQ(b.compare(0, 4, "LMN1"), 0);
  uint32_t header = 0;
  std::memcpy(&d.n, b.data() + 4, 4);
  std::memcpy(&d.flags, b.data() + 8, 4);
  std::memcpy(&header, b.data() + 12, 4);
  EXPECT_EQ(header, 64u);
  std::memcpy(d.origin, b.data() + 16, 24);
  std::memcpy(&d.scale, b.data() + 40, 8);
  std::memcpy(&d.colored, b.data() + 48, 4);
  size_t o = 64;
  auto take = [&](auto* v, size_t count, size_t bytes) {
    v->resize(count);
    std::memcpy(v->data(), b.data() + o, count * bytes);
    o += Pad4(count * bytes);
  };
  take(&d.q, 3 * d.n, 2);
  take(&d.rgb, 3 * d.n, 1);
  take(&d.image, d.n, 2);
  take(&d.score, d.n, 1);
  take(&d.index, d.n, 4);
  EXPECT_EQ(o, b.size());
  return d;
}

struct Fixture {
  testing::TempDir tmp{"limner_tile_server"};
  std::string dir = tmp.path(), store_dir;
  PointCloud cloud = testing::RandomUtmBlock(40000, 4);
  Fixture() {
    WritePointCloudPly(dir + "/map.ply", cloud, true);
    IngestOptions o;
    o.tile_size_m = 16;
    store_dir = dir + "/store";
    IngestMap(dir + "/map.ply", store_dir, o);
  }
};

TEST(TileServer, NodesHoldEveryPointOnceAtSubMillimetrePrecision) {
  Fixture f;
  TileServer server(f.store_dir);
  LodHierarchy lod(f.store_dir);
  std::vector<int> seen(f.cloud.size(), 0);
  double worst = 0;
  for (const LodNode& n : lod.nodes()) {
    const auto node = server.Node(n.Key(), MergeMode::kReliability);
    const Decoded d = Decode(node->body);
    ASSERT_EQ(d.n, n.num_points);
    EXPECT_EQ(d.colored, 0u);
    EXPECT_EQ(d.flags & 1, 0u);
    for (uint32_t i = 0; i < d.n; ++i) {
      ASSERT_LT(d.index[i], f.cloud.size());
      ++seen[d.index[i]];
      const Eigen::Vector3d& want = f.cloud.positions[d.index[i]];
      for (int a = 0; a < 3; ++a)
        worst = std::max(worst, std::abs(d.origin[a] + d.q[3 * i + a] * d.scale - want[a]));
      EXPECT_EQ(d.image[i], kNoImage);
      EXPECT_EQ(d.rgb[3 * i], d.rgb[3 * i + 1]);  // gray
    }
  }
  for (size_t i = 0; i < seen.size(); ++i) ASSERT_EQ(seen[i], 1) << "point " << i;
  // Tile-relative float storage plus 16-bit node offsets.
  EXPECT_LT(worst, 1e-3);
  EXPECT_THROW(server.Node("9-0-0-0", MergeMode::kReliability), NotFound);
  EXPECT_EQ(server.NodeVersion("9-0-0-0"), "");
}

TEST(TileServer, ColorsChangeVersionsOfTheNodesOverTouchedTilesOnly) {
  Fixture f;
  TileStore store(f.store_dir);
  TileCache cache(store, 64 << 20);
  CandidateStore cs(store, &cache);
  CandidateMergeOptions merge;
  // The session's merge state (gains, mode) is recorded once; merges that
  // rewrite it unchanged must not look like a change of every node.
  cs.WriteMergeState(merge);
  TileServer server(f.store_dir);
  LodHierarchy lod(f.store_dir);
  const std::string root = lod.nodes().front().Key();
  std::map<std::string, std::string> before;
  for (const LodNode& n : lod.nodes()) before[n.Key()] = server.NodeVersion(n.Key());
  const auto uncolored = server.Node(root, MergeMode::kReliability);
  EXPECT_EQ(server.Node(root, MergeMode::kReliability), uncolored) << "served from the cache";
  EXPECT_NE(TileServer::Etag(before[root], MergeMode::kReliability),
            TileServer::Etag(before[root], MergeMode::kMean));

  // One image colors the points of the map's first tile.
  const TileData first = store.ReadTile(store.tiles().front().id);
  CandidateList list;
  for (size_t i = 0; i < first.size(); ++i) {
    Candidate c{};
    c.point = first.source_index[i];
    c.image = 3;
    c.rgb[0] = 200, c.rgb[1] = 40, c.rgb[2] = 10;
    c.incidence_deg = 10;
    c.range_m = 5;
    c.score = 0.5f;
    list.push_back(c);
  }
  cs.AddImage(3, list, merge);
  // Versions are rechecked at most every 250 ms while colors keep changing.
  std::this_thread::sleep_for(std::chrono::milliseconds(300));

  const auto colored = server.Node(root, MergeMode::kReliability);
  EXPECT_NE(colored->version, uncolored->version);
  const Decoded d = Decode(colored->body);
  EXPECT_GT(d.colored, 0u);
  std::set<uint32_t> in_first(first.source_index.begin(), first.source_index.end());
  for (uint32_t i = 0; i < d.n; ++i) {
    if (in_first.count(d.index[i])) {
      EXPECT_EQ(d.image[i], 3);
      EXPECT_EQ(d.rgb[3 * i], 200);
      EXPECT_EQ(d.score[i], 128);  // 0.5 * 255, rounded
    } else {
      EXPECT_EQ(d.image[i], kNoImage);
    }
  }
  // Nodes inside other tiles keep their versions; nodes over the first
  // tile (its ancestors and descendants) change.
  const LodGeometry& g = lod.geometry();
  const Eigen::Vector3d corner =
      (store.tiles().front().origin - g.cube_origin) / g.NodeSize(g.tile_depth);
  const int64_t tx = std::llround(corner.x()), ty = std::llround(corner.y()),
                tz = std::llround(corner.z());
  size_t changed = 0, kept = 0;
  for (const LodNode& n : lod.nodes()) {
    const int s = n.depth - g.tile_depth;
    const bool covers = s >= 0 ? (n.x >> s) == tx && (n.y >> s) == ty && (n.z >> s) == tz
                               : (tx >> -s) == n.x && (ty >> -s) == n.y && (tz >> -s) == n.z;
    const bool differs = server.NodeVersion(n.Key()) != before[n.Key()];
    EXPECT_EQ(differs, covers) << n.Key();
    (differs ? changed : kept)++;
  }
  EXPECT_GT(changed, 1u);
  EXPECT_GT(kept, 0u);
  EXPECT_NE(server.HierarchyJson().find(server.NodeVersion(root)), std::string::npos);
}

size_t CountNodeFiles(const std::string& store_dir) {
  size_t n = 0;
  for (const auto& e : fs::directory_iterator(store_dir + "/nodes"))
    n += e.path().extension() == ".lmn";
  return n;
}

TEST(TileServer, NodeFilesHoldTheEncodedCoarseNodesAndFollowColorChanges) {
  Fixture f;
  TileStore store(f.store_dir);
  TileCache cache(store, 64 << 20);
  CandidateStore cs(store, &cache);
  CandidateMergeOptions merge;
  cs.WriteMergeState(merge);
  LodHierarchy lod(f.store_dir);
  const std::vector<MergeMode> modes = {MergeMode::kReliability, MergeMode::kFirst,
                                        MergeMode::kMean};
  std::vector<std::string> coarse;
  for (const LodNode& n : lod.nodes())
    if (n.depth <= lod.geometry().tile_depth) coarse.push_back(n.Key());
  ASSERT_GT(coarse.size(), 1u) << "the fixture must have levels above the tiles";

  const NodeFilesSummary built = BuildNodeFiles(f.store_dir);
  EXPECT_EQ(built.nodes, coarse.size());
  EXPECT_EQ(built.files, 3 * coarse.size());
  EXPECT_EQ(CountNodeFiles(f.store_dir), 3 * coarse.size());
  EXPECT_TRUE(fs::exists(f.store_dir + "/nodes/gray.txt"));
  EXPECT_EQ(BuildNodeFiles(f.store_dir).files, 0u) << "nothing changed, nothing rewritten";

  // Reference bytes: encoded from the tiles by a server that finds no files.
  fs::rename(f.store_dir + "/nodes", f.dir + "/nodes.built");
  std::map<std::string, std::string> want;
  {
    TileServer reference(f.store_dir);
    for (const std::string& key : coarse)
      for (MergeMode m : modes) want[key + MergeModeName(m)] = reference.Node(key, m)->body;
    EXPECT_EQ(reference.node_file_hits(), 0u);
  }
  fs::remove_all(f.store_dir + "/nodes");
  fs::rename(f.dir + "/nodes.built", f.store_dir + "/nodes");
  TileServer server(f.store_dir);
  for (const std::string& key : coarse)
    for (MergeMode m : modes)
      EXPECT_EQ(server.Node(key, m)->body, want[key + MergeModeName(m)]) << key;
  EXPECT_EQ(server.node_file_hits(), 3 * coarse.size());

  // Colors arrive in the first tile: the covering coarse nodes get new
  // versions, their old files no longer match and are not served.
  const std::string root = coarse.front();
  const std::string old_version = server.NodeVersion(root);
  const TileData first = store.ReadTile(store.tiles().front().id);
  CandidateList list;
  for (size_t i = 0; i < first.size(); ++i) {
    Candidate c{};
    c.point = first.source_index[i];
    c.image = 2;
    c.rgb[0] = 30, c.rgb[1] = 220, c.rgb[2] = 90;
    c.incidence_deg = 10;
    c.range_m = 5;
    c.score = 0.25f;
    list.push_back(c);
  }
  cs.AddImage(2, list, merge);
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  const uint64_t hits = server.node_file_hits();
  const auto fresh = server.Node(root, MergeMode::kReliability);
  EXPECT_NE(fresh->version, old_version);
  EXPECT_EQ(server.node_file_hits(), hits) << "a stale file must not be served";
  EXPECT_GT(Decode(fresh->body).colored, 0u);

  const NodeFilesSummary rebuilt = BuildNodeFiles(f.store_dir);
  EXPECT_GT(rebuilt.files, 0u);
  EXPECT_LT(rebuilt.files, 3 * coarse.size()) << "nodes away from the tile keep their files";
  EXPECT_EQ(rebuilt.removed, rebuilt.files) << "one old file per rewritten one";
  EXPECT_EQ(CountNodeFiles(f.store_dir), 3 * coarse.size());
  TileServer reopened(f.store_dir);
  const auto served = reopened.Node(root, MergeMode::kReliability);
  EXPECT_EQ(reopened.node_file_hits(), 1u);
  EXPECT_EQ(served->version, fresh->version);
  EXPECT_EQ(served->body, fresh->body);
  const Decoded d = Decode(served->body);
  std::set<uint32_t> in_first(first.source_index.begin(), first.source_index.end());
  for (uint32_t i = 0; i < d.n; ++i)
    if (in_first.count(d.index[i])) {
      EXPECT_EQ(d.rgb[3 * i + 1], 220);
    }
}

}  // namespace
}  // namespace limner::storage
