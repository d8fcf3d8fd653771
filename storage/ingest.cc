#include "storage/ingest.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <cstring>
#include <deque>
#include <filesystem>
#include <mutex>
#include <thread>
#include <unordered_map>

#include "engine/core/check.h"
#include "engine/core/point_reader.h"
#include "engine/parallel.h"
#include "storage/spatial_index.h"
#include "storage/tile_catalog.h"
#include "storage/tile_store.h"

namespace limner::storage {
namespace fs = std::filesystem;
namespace {

using Clock = std::chrono::steady_clock;
double Since(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

// One buffered point: position relative to its tile's origin.
struct Rec {
  float x, y, z, intensity;
  uint32_t source_index;
};
static_assert(sizeof(Rec) == 20, "spill record layout");

// Tiles buffer points in fixed blocks drawn from a pool: no vector regrowth
// copies, freed blocks are reused (no fresh page faults), and the buffer
// bound is simply the number of blocks.
constexpr size_t kBlockRecs = 16384;
struct Block {
  Rec recs[kBlockRecs];
};

struct Slot {
  TileKey key;
  std::vector<Block*> blocks;
  size_t last_fill = kBlockRecs;  // records in blocks.back()
  uint64_t count = 0;
  uint64_t spilled = 0;  // records in the spill file
  Eigen::AlignedBox3d bounds;
  size_t buffered() const {
    return blocks.empty() ? 0 : (blocks.size() - 1) * kBlockRecs + last_fill;
  }
};

class BlockPool {
 public:
  ~BlockPool() {
    for (Block* b : free_) delete b;
  }
  Block* Get() {
    if (free_.empty()) {
      ++allocated_;
      return new Block;
    }
    Block* b = free_.back();
    free_.pop_back();
    return b;
  }
  void Put(Block* b) { free_.push_back(b); }
  bool Exhausted(size_t max_blocks) const { return free_.empty() && allocated_ >= max_blocks; }
  void Release(Block* b) {  // give memory back (finalize phase)
    delete b;
  }

 private:
  std::vector<Block*> free_;
  size_t allocated_ = 0;
};

void WriteAll(int fd, const void* data, size_t bytes, const std::string& path) {
  const char* p = static_cast<const char*>(data);
  while (bytes > 0) {
    const ssize_t w = ::write(fd, p, bytes);
    LIMNER_CHECK(w > 0, path << ": write failed: " << std::strerror(errno));
    p += w;
    bytes -= static_cast<size_t>(w);
  }
}

void FsyncPath(const std::string& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  LIMNER_CHECK(fd >= 0, path << ": cannot open for fsync: " << std::strerror(errno));
  const int rc = ::fsync(fd);
  ::close(fd);
  LIMNER_CHECK(rc == 0, path << ": fsync failed: " << std::strerror(errno));
}

// Bounded hand-off from the reader thread, so parsing overlaps partitioning
// while at most `capacity` chunks are in memory.
class ChunkQueue {
 public:
  explicit ChunkQueue(size_t capacity) : capacity_(capacity) {}
  void Push(PointCloud&& c) {
    std::unique_lock<std::mutex> lock(m_);
    cv_.wait(lock, [&] { return q_.size() < capacity_ || closed_; });
    q_.push_back(std::move(c));
    cv_.notify_all();
  }
  void Close(std::exception_ptr error = nullptr) {
    std::lock_guard<std::mutex> lock(m_);
    closed_ = true;
    if (error) error_ = error;
    cv_.notify_all();
  }
  bool Pop(PointCloud* out) {
    std::unique_lock<std::mutex> lock(m_);
    cv_.wait(lock, [&] { return !q_.empty() || closed_; });
    if (q_.empty()) {
      if (error_) std::rethrow_exception(error_);
      return false;
    }
    *out = std::move(q_.front());
    q_.pop_front();
    cv_.notify_all();
    return true;
  }
  void Abandon() {  // consumer failed: let the producer finish
    std::lock_guard<std::mutex> lock(m_);
    closed_ = true;
    q_.clear();
    cv_.notify_all();
  }

 private:
  size_t capacity_;
  std::deque<PointCloud> q_;
  bool closed_ = false;
  std::exception_ptr error_;
  std::mutex m_;
  std::condition_variable cv_;
};

void ResetStoreDir(const std::string& dir) {
  fs::create_directories(dir);
  for (const char* sub : {"tiles", "spill", "lod", "normals", "candidates", "colors"})
    fs::remove_all(fs::path(dir) / sub);
  for (const char* f : {"point_tiles.bin", "point_tiles.bin.tmp", "index.vdb", "index.vdb.tmp"})
    fs::remove(fs::path(dir) / f);
  fs::create_directories(fs::path(dir) / "tiles");
  fs::create_directories(fs::path(dir) / "spill");
  fs::create_directories(fs::path(dir) / "lod");
}

}  // namespace

void IngestOptions::Validate() const {
  LIMNER_CHECK(tile_size_m > 0 && std::isfinite(tile_size_m),
               "tile_size_m must be > 0, got " << tile_size_m);
  LIMNER_CHECK(chunk_points > 0, "chunk_points must be > 0");
  LIMNER_CHECK(buffer_mb >= 1, "buffer_mb must be >= 1");
  LIMNER_CHECK(voxel_size_m > 0 && voxel_size_m <= tile_size_m,
               "voxel_size_m must be in (0, tile_size_m], got " << voxel_size_m);
  LIMNER_CHECK(threads >= 0, "threads must be >= 0");
  lod.Validate();
}

IngestResult IngestMap(const std::string& map_path, const std::string& dir,
                       const IngestOptions& options) {
  options.Validate();
  const auto t0 = Clock::now();
  IngestResult result;
  // Open the input first: a bad path should not wipe an existing store.
  std::unique_ptr<PointReader> reader = OpenPointReader(map_path);
  const MapHeader header = reader->header();
  LIMNER_CHECK(
      header.point_count < (uint64_t{1} << 32),
      map_path << ": " << header.point_count << " points exceed the 2^32 source_index range");
  result.has_intensity = header.has_intensity;

  fs::create_directories(dir);
  {
    const StoreStatus before = InspectStore(dir);
    result.restarted_incomplete = before.exists && before.state == "ingesting";
  }
  auto db = OpenTileCatalog(dir);
  {
    Transaction tx(*db);
    db->Execute("DELETE FROM tiles; DELETE FROM lod_nodes;");
    SetMeta(*db, "state", "ingesting");
    SetMeta(*db, "source", fs::absolute(map_path).string());
    SetMeta(*db, "points", "0");
    tx.Commit();
  }
  ResetStoreDir(dir);

  const double s = options.tile_size_m;
  const std::string spill_dir = dir + "/spill";
  const std::string point_tiles_tmp = dir + "/point_tiles.bin.tmp";
  const int map_fd =
      ::open(point_tiles_tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  LIMNER_CHECK(map_fd >= 0, point_tiles_tmp << ": cannot create: " << std::strerror(errno));

  std::vector<Slot> slots;
  std::unordered_map<uint64_t, uint32_t> slot_of;
  const size_t max_blocks = std::max<size_t>(1, (options.buffer_mb << 20) / sizeof(Block));
  BlockPool pool;

  // Spills the largest buffers until a quarter of the blocks are free, so
  // spills are few and large (sequential appends).
  auto spill = [&] {
    std::vector<uint32_t> order;
    size_t in_use = 0;
    for (uint32_t i = 0; i < slots.size(); ++i) {
      if (slots[i].blocks.empty()) continue;
      order.push_back(i);
      in_use += slots[i].blocks.size();
    }
    std::sort(order.begin(), order.end(), [&](uint32_t a, uint32_t b) {
      return slots[a].blocks.size() > slots[b].blocks.size();
    });
    size_t freed = 0;
    for (uint32_t i : order) {
      if (freed * 4 >= in_use) break;
      Slot& sl = slots[i];
      const std::string path = spill_dir + "/" + std::to_string(i) + ".spill";
      const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
      LIMNER_CHECK(fd >= 0, path << ": cannot open: " << std::strerror(errno));
      const size_t n = sl.buffered();
      for (size_t k = 0; k < sl.blocks.size(); ++k) {
        const size_t m = k + 1 == sl.blocks.size() ? sl.last_fill : kBlockRecs;
        WriteAll(fd, sl.blocks[k]->recs, m * sizeof(Rec), path);
        pool.Put(sl.blocks[k]);
      }
      ::close(fd);
      freed += sl.blocks.size();
      sl.blocks.clear();
      sl.last_fill = kBlockRecs;
      sl.spilled += n;
      result.spilled_bytes += n * sizeof(Rec);
    }
  };

  // ---- pass 1: stream, partition, spill ----
  ChunkQueue queue(2);
  std::thread producer([&] {
    try {
      for (;;) {
        PointCloud chunk;
        chunk.reserve(options.chunk_points, header.has_intensity, header.has_timestamp);
        if (reader->ReadChunk(options.chunk_points, &chunk) == 0) break;
        queue.Push(std::move(chunk));
      }
      queue.Close();
    } catch (...) {
      queue.Close(std::current_exception());
    }
  });
  uint64_t next_index = 0;
  std::vector<uint32_t> chunk_tiles;
  try {
    PointCloud chunk;
    uint64_t last_key = ~uint64_t{0};
    uint32_t last_slot = 0;
    while (queue.Pop(&chunk)) {
      const size_t n = chunk.size();
      chunk_tiles.resize(n);
      const bool with_i = chunk.has_intensity();
      for (size_t i = 0; i < n; ++i) {
        const Eigen::Vector3d& p = chunk.positions[i];
        const TileKey key{static_cast<int32_t>(std::floor(p.x() / s)),
                          static_cast<int32_t>(std::floor(p.y() / s)),
                          static_cast<int32_t>(std::floor(p.z() / s))};
        const uint64_t packed = PackTileKey(key);
        if (packed != last_key) {
          auto [it, inserted] = slot_of.try_emplace(packed, static_cast<uint32_t>(slots.size()));
          if (inserted) {
            slots.emplace_back();
            slots.back().key = key;
          }
          last_key = packed;
          last_slot = it->second;
        }
        if (slots[last_slot].last_fill == kBlockRecs) {
          if (pool.Exhausted(max_blocks)) spill();
          slots[last_slot].blocks.push_back(pool.Get());
          slots[last_slot].last_fill = 0;
        }
        Slot& sl = slots[last_slot];
        const Eigen::Vector3d origin(key.x * s, key.y * s, key.z * s);
        const Eigen::Vector3d rel = p - origin;
        sl.blocks.back()->recs[sl.last_fill++] = Rec{
            static_cast<float>(rel.x()), static_cast<float>(rel.y()), static_cast<float>(rel.z()),
            with_i ? chunk.intensity[i] : 0.f, static_cast<uint32_t>(next_index + i)};
        sl.bounds.extend(p);
        ++sl.count;
        chunk_tiles[i] = last_slot;
      }
      WriteAll(map_fd, chunk_tiles.data(), n * sizeof(uint32_t), point_tiles_tmp);
      next_index += n;
      if (options.progress)
        std::fprintf(stderr, "\ringest: read %llu / %llu points, %zu tiles",
                     static_cast<unsigned long long>(next_index),
                     static_cast<unsigned long long>(header.point_count), slots.size());
    }
  } catch (...) {
    queue.Abandon();
    producer.join();
    ::close(map_fd);
    throw;
  }
  producer.join();
  LIMNER_CHECK(::close(map_fd) == 0, point_tiles_tmp << ": close failed");
  if (options.progress) std::fprintf(stderr, "\n");
  LIMNER_CHECK(next_index == header.point_count, map_path << ": read " << next_index
                                                          << " points but the header declares "
                                                          << header.point_count);
  result.points = next_index;
  result.tiles = slots.size();
  result.read_seconds = Since(t0);
  const auto t1 = Clock::now();

  // ---- pass 2: assemble tiles, LOD, index ----
  LodGeometry lod_geometry;
  if (!slots.empty()) {
    TileKey lo = slots[0].key, hi = slots[0].key;
    for (const Slot& sl : slots) {
      lo = {std::min(lo.x, sl.key.x), std::min(lo.y, sl.key.y), std::min(lo.z, sl.key.z)};
      hi = {std::max(hi.x, sl.key.x), std::max(hi.y, sl.key.y), std::max(hi.z, sl.key.z)};
    }
    const int extent = std::max({hi.x - lo.x, hi.y - lo.y, hi.z - lo.z}) + 1;
    int depth = 0;
    while ((1 << depth) < extent) ++depth;
    lod_geometry.cube_origin = Eigen::Vector3d(lo.x * s, lo.y * s, lo.z * s);
    lod_geometry.cube_size = s * double(1 << depth);
    lod_geometry.tile_depth = depth;
    lod_geometry.grid = options.lod.grid;
  }
  std::unique_ptr<LodBuilder> lod;
  if (options.build_lod) lod = std::make_unique<LodBuilder>(dir, lod_geometry, options.lod);
  SpatialIndexBuilder index(s, options.voxel_size_m);
  std::vector<TileInfo> infos(slots.size());
  std::mutex max_mutex;
  ParallelFor(
      slots.size(), options.threads,
      [&](size_t b, size_t e) {
        for (size_t id = b; id < e; ++id) {
          Slot& sl = slots[id];
          TileData tile;
          tile.id = static_cast<uint32_t>(id);
          tile.origin = Eigen::Vector3d(sl.key.x * s, sl.key.y * s, sl.key.z * s);
          const size_t n = sl.count;
          tile.positions.resize(n);
          tile.source_index.resize(n);
          if (header.has_intensity) tile.intensity.resize(n);
          size_t at = 0;
          auto take = [&](const Rec* r, size_t m) {
            for (size_t k = 0; k < m; ++k, ++at) {
              tile.positions[at] = Eigen::Vector3f(r[k].x, r[k].y, r[k].z);
              tile.source_index[at] = r[k].source_index;
              if (header.has_intensity) tile.intensity[at] = r[k].intensity;
            }
          };
          if (sl.spilled > 0) {
            const std::string path = spill_dir + "/" + std::to_string(id) + ".spill";
            const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
            LIMNER_CHECK(fd >= 0, path << ": cannot open: " << std::strerror(errno));
            std::vector<Rec> part(kBlockRecs);
            uint64_t left = sl.spilled;
            while (left > 0) {
              const size_t m = std::min<uint64_t>(left, kBlockRecs);
              size_t done = 0;
              while (done < m * sizeof(Rec)) {
                const ssize_t r =
                    ::read(fd, reinterpret_cast<char*>(part.data()) + done, m * sizeof(Rec) - done);
                LIMNER_CHECK(r > 0, path << ": short read");
                done += static_cast<size_t>(r);
              }
              take(part.data(), m);
              left -= m;
            }
            ::close(fd);
            fs::remove(path);
          }
          for (size_t k = 0; k < sl.blocks.size(); ++k) {
            take(sl.blocks[k]->recs, k + 1 == sl.blocks.size() ? sl.last_fill : kBlockRecs);
            pool.Release(sl.blocks[k]);
          }
          sl.blocks.clear();
          LIMNER_CHECK(at == n,
                       "tile " << id << ": " << at << " points assembled, " << n << " partitioned");
          TileInfo& info = infos[id];
          info.id = tile.id;
          info.key = sl.key;
          info.origin = tile.origin;
          info.bounds = sl.bounds;
          info.point_count = n;
          info.file = TileFileName(tile.id);
          WriteTileFile(dir + "/" + info.file + ".tmp", tile);
          if (lod) lod->AddTile(tile);
          index.AddTile(info, tile);
          std::lock_guard<std::mutex> lock(max_mutex);
          result.max_tile_points = std::max(result.max_tile_points, n);
        }
      },
      1);
  std::vector<LodNode> nodes;
  if (lod) nodes = lod->Finish();
  result.lod_nodes = nodes.size();

  result.tiles_seconds = Since(t1);
  const auto t2 = Clock::now();
  // One filesystem-wide sync makes every tile temporary durable at once;
  // an fsync per tile would cost a device flush per file.
  {
    const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    LIMNER_CHECK(fd >= 0, dir << ": cannot open: " << std::strerror(errno));
    const int rc = ::syncfs(fd);
    ::close(fd);
    LIMNER_CHECK(rc == 0, dir << ": syncfs failed: " << std::strerror(errno));
  }
  for (const TileInfo& info : infos)
    fs::rename(dir + "/" + info.file + ".tmp", dir + "/" + info.file);
  fs::rename(point_tiles_tmp, dir + "/point_tiles.bin");
  index.Write(dir + "/index.vdb");
  FsyncPath(dir + "/tiles");
  FsyncPath(dir);
  result.sync_seconds = Since(t2);

  {
    Transaction tx(*db);
    Statement ins(*db,
                  "INSERT INTO tiles (id, kx, ky, kz, ox, oy, oz, min_x, min_y, min_z, max_x,"
                  " max_y, max_z, point_count, file, bytes) VALUES"
                  " (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16)");
    for (const TileInfo& t : infos) {
      const uint64_t bytes = 56 + t.point_count * (header.has_intensity ? 20 : 16) + 8;
      ins.Bind(1, int64_t{t.id})
          .Bind(2, int64_t{t.key.x})
          .Bind(3, int64_t{t.key.y})
          .Bind(4, int64_t{t.key.z});
      for (int a = 0; a < 3; ++a) ins.Bind(5 + a, t.origin[a]);
      for (int a = 0; a < 3; ++a) ins.Bind(8 + a, t.bounds.min()[a]);
      for (int a = 0; a < 3; ++a) ins.Bind(11 + a, t.bounds.max()[a]);
      ins.Bind(14, static_cast<int64_t>(t.point_count))
          .Bind(15, t.file)
          .Bind(16, static_cast<int64_t>(bytes));
      ins.Run();
    }
    if (lod) WriteLodNodes(*db, lod_geometry, nodes);
    char buf[64];
    std::snprintf(buf, sizeof(buf), "%.17g", s);
    SetMeta(*db, "tile_size", buf);
    std::snprintf(buf, sizeof(buf), "%.17g", options.voxel_size_m);
    SetMeta(*db, "voxel_size", buf);
    SetMeta(*db, "points", std::to_string(result.points));
    SetMeta(*db, "has_intensity", header.has_intensity ? "1" : "0");
    SetMeta(*db, "lod", lod ? "1" : "0");
    SetMeta(*db, "state", "complete");
    tx.Commit();
  }
  fs::remove_all(spill_dir);
  result.finalize_seconds = Since(t1);
  result.seconds = Since(t0);
  return result;
}

}  // namespace limner::storage
