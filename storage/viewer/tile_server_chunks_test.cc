// Hierarchy chunks (storage/tile_server.h): decoding every chunk reachable
// from 0-0-0-0, following proxies, gives back exactly the node table with
// the keys, points, bounds and versions of hierarchy.json; chunk roots are
// the only keys served, and a colors change shows in the chunks' versions.
// The Potree 2.0 layout, read the way Potree's loader reads it, gives the
// same tree, and octree.bin holds each node's points at 1 mm.
#include <gtest/gtest.h>

#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "engine/io/ply_io.h"
#include "storage/errors.h"
#include "storage/ingest.h"
#include "storage/lod.h"
#include "storage/viewer/tile_server.h"
#include "tests/support/random_cloud.h"
#include "tests/support/temp_dir.h"

namespace limner::storage {
namespace {

namespace fs = std::filesystem;
constexpr size_t kHeaderBytesForTest = 64;  // LMN1 node header

struct Record {
  std::string key;
  int type = 0, mask = 0;
  uint32_t points = 0;
  uint64_t version = 0;
  float bounds[6] = {};
};

struct Chunk {
  uint32_t grid = 0, levels = 0, nodes_total = 0;
  double origin[3] = {}, cube_size = 0;
  uint64_t identity = 0, points = 0;
  std::vector<Record> records;
};

struct Key {
  int d;
  int64_t x, y, z;
};
Key ParseKey(const std::string& k) {
  Key r{};
  EXPECT_EQ(std::sscanf(k.c_str(), "%d-%ld-%ld-%ld", &r.d, &r.x, &r.y, &r.z), 4) << k;
  return r;
}

// What a viewer does: keys from the root key, breadth first, children in
// octant order.
Chunk Decode(const std::string& b, const std::string& root_key) {
  Chunk c;
  EXPECT_EQ(b.compare(0, 4, "LMH1"), 0);
  uint32_t n = 0, record_bytes = 0, header_bytes = 0;
  std::memcpy(&n, b.data() + 4, 4);
  std::memcpy(&record_bytes, b.data() + 8, 4);
  std::memcpy(&header_bytes, b.data() + 12, 4);
  EXPECT_EQ(record_bytes, kChunkRecordBytes);
  EXPECT_EQ(header_bytes, kChunkHeaderBytes);
  EXPECT_EQ(b.size(), header_bytes + size_t(n) * record_bytes);
  std::memcpy(c.origin, b.data() + 16, 24);
  std::memcpy(&c.cube_size, b.data() + 40, 8);
  std::memcpy(&c.grid, b.data() + 48, 4);
  std::memcpy(&c.levels, b.data() + 52, 4);
  std::memcpy(&c.identity, b.data() + 56, 8);
  std::memcpy(&c.points, b.data() + 64, 8);
  std::memcpy(&c.nodes_total, b.data() + 72, 4);
  std::vector<Key> keys{ParseKey(root_key)};
  for (uint32_t i = 0; i < n; ++i) {
    const char* r = b.data() + header_bytes + size_t(i) * record_bytes;
    Record rec;
    rec.type = uint8_t(r[0]);
    rec.mask = uint8_t(r[1]);
    std::memcpy(&rec.points, r + 4, 4);
    std::memcpy(&rec.version, r + 8, 8);
    std::memcpy(rec.bounds, r + 16, 24);
    EXPECT_LT(i, keys.size()) << "more records than the masks announce";
    if (i >= keys.size()) break;
    const Key k = keys[i];
    rec.key = std::to_string(k.d) + "-" + std::to_string(k.x) + "-" + std::to_string(k.y) + "-" +
              std::to_string(k.z);
    if (rec.type == 0)
      for (int o = 0; o < 8; ++o)
        if (rec.mask & (1 << o))
          keys.push_back(
              {k.d + 1, 2 * k.x + ((o >> 2) & 1), 2 * k.y + ((o >> 1) & 1), 2 * k.z + (o & 1)});
    c.records.push_back(rec);
  }
  EXPECT_EQ(keys.size(), n) << "masks announce more records than the chunk holds";
  return c;
}

struct Fixture {
  testing::TempDir tmp{"limner_chunks"};
  std::string dir = tmp.path(), store_dir;
  Fixture() {
    WritePointCloudPly(dir + "/map.ply", testing::RandomUtmBlock(60000, 7), true);
    IngestOptions o;
    o.tile_size_m = 16;
    // A coarse sampling grid: a hierarchy deeper than one chunk.
    o.lod.grid = 16;
    o.lod.target_node_points = 300;
    store_dir = dir + "/store";
    IngestMap(dir + "/map.ply", store_dir, o);
  }
};

// Every chunk reachable from the root, by root key.
std::map<std::string, Chunk> AllChunks(TileServer& server) {
  std::map<std::string, Chunk> out;
  std::vector<std::string> todo{"0-0-0-0"};
  while (!todo.empty()) {
    const std::string key = todo.back();
    todo.pop_back();
    const Chunk c = Decode(*server.HierarchyChunk(key), key);
    for (size_t i = 0; i < c.records.size(); ++i) {
      const Record& r = c.records[i];
      if (r.type == 2) {
        EXPECT_NE(r.mask, 0);
        EXPECT_GT(i, 0u);
        todo.push_back(r.key);
      }
      if (r.type == 1) {
        EXPECT_EQ(r.mask, 0);
      }
    }
    out[key] = c;
  }
  return out;
}

TEST(TileServerChunks, ChunksFollowedThroughProxiesGiveTheWholeHierarchy) {
  Fixture f;
  TileServer server(f.store_dir);
  LodHierarchy lod(f.store_dir);
  int max_depth = 0;
  for (const LodNode& n : lod.nodes()) max_depth = std::max(max_depth, n.depth);
  ASSERT_GT(max_depth, kChunkLevels) << "the fixture must need more than one chunk";

  const auto chunks = AllChunks(server);
  EXPECT_GT(chunks.size(), 1u);
  const nlohmann::json h = nlohmann::json::parse(server.HierarchyJson());
  std::map<std::string, nlohmann::json> want;
  for (const auto& n : h["nodes"]) want[n["key"]] = n;

  std::map<std::string, Record> got;  // proxies appear twice: as proxy and as chunk root
  for (const auto& [root, c] : chunks) {
    EXPECT_EQ(c.nodes_total, lod.nodes().size());
    EXPECT_EQ(c.points, h["points"].get<uint64_t>());
    EXPECT_EQ(c.grid, h["geometry"]["grid"].get<uint32_t>());
    EXPECT_EQ(c.levels, uint32_t(kChunkLevels));
    EXPECT_EQ(c.identity, std::stoull(server.identity(), nullptr, 16));
    EXPECT_EQ(c.records.front().key, root);
    const int root_depth = ParseKey(root).d;
    for (const Record& r : c.records) {
      const int d = ParseKey(r.key).d;
      EXPECT_LE(d, root_depth + kChunkLevels);
      if (d == root_depth + kChunkLevels) {
        EXPECT_NE(r.type, 0) << r.key;
      }
      const auto it = got.find(r.key);
      if (it != got.end()) {
        EXPECT_EQ(it->second.points, r.points);
        EXPECT_EQ(it->second.version, r.version);
        continue;
      }
      got[r.key] = r;
    }
  }
  ASSERT_EQ(got.size(), want.size());
  for (const auto& [key, r] : got) {
    ASSERT_TRUE(want.count(key)) << key;
    const auto& w = want[key];
    EXPECT_EQ(r.points, w["points"].get<uint32_t>()) << key;
    char hex[17];
    std::snprintf(hex, sizeof(hex), "%016llx", static_cast<unsigned long long>(r.version));
    EXPECT_EQ(hex, w["version"].get<std::string>()) << key;
    EXPECT_EQ(r.mask == 0, w["children"].empty()) << key;
    EXPECT_EQ(__builtin_popcount(r.mask), int(w["children"].size())) << key;
    const auto& origin = h["geometry"]["cube_origin"];
    for (int a = 0; a < 6; ++a)
      EXPECT_NEAR(r.bounds[a] + origin[a % 3].get<double>(), w["bounds"][a].get<double>(), 1e-3)
          << key;
  }
  // The root chunk is small whatever the map: only its levels.
  EXPECT_LT(chunks.at("0-0-0-0").records.size(), got.size());
}

TEST(TileServerChunks, OnlyChunkRootsAreServedAndColorsChangeVersions) {
  Fixture f;
  TileServer server(f.store_dir);
  LodHierarchy lod(f.store_dir);
  EXPECT_THROW(server.HierarchyChunk("1-0-0-0"), NotFound);  // not a chunk root
  EXPECT_THROW(server.HierarchyChunk("40-0-0-0"), NotFound);
  EXPECT_THROW(server.HierarchyChunk("garbage"), NotFound);
  const std::string before = *server.HierarchyChunk("0-0-0-0");
  EXPECT_EQ(before, *server.HierarchyChunk("0-0-0-0"));  // cached, same bytes

  // A colors file for tile 0: the covering nodes' versions change.
  fs::create_directories(f.store_dir + "/colors");
  {
    std::ofstream out(f.store_dir + "/colors/0.bin", std::ios::binary);
    out << "x";
  }
  // Versions are rescanned at most every 250 ms.
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  const std::string after = *server.HierarchyChunk("0-0-0-0");
  EXPECT_NE(before, after);
  const Chunk a = Decode(before, "0-0-0-0"), b = Decode(after, "0-0-0-0");
  ASSERT_EQ(a.records.size(), b.records.size());
  EXPECT_NE(a.records[0].version, b.records[0].version);  // the root covers every tile
}

// Potree's OctreeLoader: records of a chunk breadth first from the chunk's
// node, children named parent name + octant; a proxy (type 2) points at its
// own chunk, where it comes again as the first record.
struct PotreeNode {
  int type = 0;
  uint32_t points = 0;
  uint64_t offset = 0, size = 0;
};
void ReadPotreeChunk(const std::string& h, uint64_t at, uint64_t bytes, const std::string& name,
                     std::map<std::string, PotreeNode>* out) {
  ASSERT_EQ(bytes % kPotreeRecordBytes, 0u);
  ASSERT_LE(at + bytes, h.size());
  std::vector<std::string> names{name};
  for (size_t i = 0; i < bytes / kPotreeRecordBytes; ++i) {
    ASSERT_LT(i, names.size());
    const char* r = h.data() + at + i * kPotreeRecordBytes;
    PotreeNode n;
    n.type = uint8_t(r[0]);
    const int mask = uint8_t(r[1]);
    std::memcpy(&n.points, r + 2, 4);
    std::memcpy(&n.offset, r + 6, 8);
    std::memcpy(&n.size, r + 14, 8);
    if (n.type == 2) {
      ASSERT_GT(i, 0u);
      ReadPotreeChunk(h, n.offset, n.size, names[i], out);
      continue;
    }
    (*out)[names[i]] = n;
    for (int c = 0; c < 8; ++c)
      if (mask & (1 << c)) names.push_back(names[i] + char('0' + c));
  }
}

// The Potree name ("r" + octants) of an EPT key.
std::string PotreeName(const LodNode& n) {
  std::string name = "r";
  for (int d = n.depth - 1; d >= 0; --d)
    name += char('0' + (((n.x >> d) & 1) << 2 | ((n.y >> d) & 1) << 1 | ((n.z >> d) & 1)));
  return name;
}

TEST(TileServerChunks, PotreeLayoutReadsBackAsTheSameTreeAndPoints) {
  Fixture f;
  TileServer server(f.store_dir);
  LodHierarchy lod(f.store_dir);
  const auto& p = server.Potree();
  const nlohmann::json m = nlohmann::json::parse(p.metadata);
  EXPECT_EQ(m["version"], "2.0");
  EXPECT_EQ(m["encoding"], "DEFAULT");
  EXPECT_EQ(m["hierarchy"]["stepSize"], kChunkLevels);
  EXPECT_EQ(m["attributes"][0]["name"], "position");
  EXPECT_EQ(m["attributes"][1]["name"], "rgb");
  const uint64_t first = m["hierarchy"]["firstChunkSize"];
  std::map<std::string, PotreeNode> got;
  ReadPotreeChunk(p.hierarchy, 0, first, "r", &got);
  ASSERT_EQ(got.size(), lod.nodes().size());
  uint64_t points = 0;
  for (size_t i = 0; i < lod.nodes().size(); ++i) {
    const LodNode& n = lod.nodes()[i];
    const auto it = got.find(PotreeName(n));
    ASSERT_NE(it, got.end()) << n.Key();
    EXPECT_EQ(it->second.points, n.num_points);
    EXPECT_EQ(it->second.offset, p.offsets[i]);
    EXPECT_EQ(it->second.size, uint64_t(n.num_points) * kPotreeBytesPerPoint);
    points += n.num_points;
  }
  EXPECT_EQ(points, m["points"].get<uint64_t>());
  EXPECT_EQ(p.offsets.back(), points * kPotreeBytesPerPoint);

  // A deep node's points: int32 * scale + offset lands on the LMN1 positions.
  const size_t i = lod.nodes().size() - 1;
  const std::string bytes = server.PotreeNode(i, MergeMode::kReliability);
  ASSERT_EQ(bytes.size(), p.offsets[i + 1] - p.offsets[i]);
  const std::string lmn = server.Node(lod.nodes()[i].Key(), MergeMode::kReliability)->body;
  double o[4];
  std::memcpy(o, lmn.data() + 16, 32);
  const double scale = m["scale"][0], off[3] = {m["offset"][0], m["offset"][1], m["offset"][2]};
  for (uint32_t k = 0; k < lod.nodes()[i].num_points; ++k) {
    int32_t xyz[3];
    uint16_t q[3], rgb[3];
    std::memcpy(xyz, bytes.data() + k * kPotreeBytesPerPoint, 12);
    std::memcpy(rgb, bytes.data() + k * kPotreeBytesPerPoint + 12, 6);
    std::memcpy(q, lmn.data() + kHeaderBytesForTest + 6 * k, 6);
    for (int a = 0; a < 3; ++a)
      ASSERT_NEAR(off[a] + xyz[a] * scale, o[a] + q[a] * o[3], 0.6e-3) << k;
    EXPECT_EQ(rgb[0] % 257, 0);  // 8-bit gray, widened
  }
}

}  // namespace
}  // namespace limner::storage
