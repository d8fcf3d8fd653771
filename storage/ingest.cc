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
#include "engine/core/parallel.h"
#include "engine/io/point_reader.h"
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
  uint64_t cells = 0;    // occupied sub-cells, kMaxSplitLevels deep (SubCell)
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

// Dense maps are first partitioned into tile_size_m tiles and then, when a
// tile would hold more than max_tile_points, every tile is cut into 2^k
// sub-tiles per axis (a finer uniform grid nested in the first one). The
// read pass cannot know the density up front, so it records which sub-cells
// each tile occupies; the split needs no second read of the input.
constexpr int kMaxSplitLevels = 2;  // at most 4 x 4 x 4 sub-tiles: 64 bits of occupancy
constexpr int kSubCellsPerAxis = 1 << kMaxSplitLevels;

// Sub-cell (0..kSubCellsPerAxis-1) of a tile-relative coordinate; one
// formula for the read pass and the split, so both agree on every point.
inline int SubCell(float rel, float cells_per_m) {
  return std::clamp(static_cast<int>(rel * cells_per_m), 0, kSubCellsPerAxis - 1);
}
inline int SubCellCode(const Rec& r, float cells_per_m) {
  return (SubCell(r.x, cells_per_m) * kSubCellsPerAxis + SubCell(r.y, cells_per_m)) *
             kSubCellsPerAxis +
         SubCell(r.z, cells_per_m);
}
// The level-`level` cell (0..8^level-1) containing a level-kMaxSplitLevels code.
inline int CoarserCell(int code, int level) {
  const int shift = kMaxSplitLevels - level;
  const int x = code / (kSubCellsPerAxis * kSubCellsPerAxis),
            y = code / kSubCellsPerAxis % kSubCellsPerAxis, z = code % kSubCellsPerAxis;
  const int n = 1 << level;
  return ((x >> shift) * n + (y >> shift)) * n + (z >> shift);
}
// Occupied level-`level` cells of a tile, as a bit set over 8^level cells.
uint64_t CellsAtLevel(uint64_t fine_cells, int level) {
  uint64_t out = 0;
  for (int code = 0; code < 64; ++code)
    if (fine_cells >> code & 1) out |= uint64_t{1} << CoarserCell(code, level);
  return out;
}

// The smallest split level at which no tile is expected to exceed
// max_points, assuming its points spread evenly over the sub-cells they
// occupy (LiDAR maps are surfaces: a 4x finer grid cuts a tile's points
// about 4-fold, not 8-fold, and the occupancy sees that).
int ChooseSplitLevel(const std::vector<Slot>& slots, size_t max_points) {
  if (max_points == 0) return 0;
  for (int level = 0; level < kMaxSplitLevels; ++level) {
    bool fits = true;
    for (const Slot& sl : slots) {
      const int occupied = std::max(1, __builtin_popcountll(CellsAtLevel(sl.cells, level)));
      if (sl.count > max_points * occupied) {
        fits = false;
        break;
      }
    }
    if (fits) return level;
  }
  return kMaxSplitLevels;
}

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

  const double s = options.tile_size_m;  // of the read pass; the split may refine it
  const float cells_per_m = static_cast<float>(kSubCellsPerAxis / s);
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
  const bool tty = options.progress && ::isatty(STDERR_FILENO);
  auto last_progress = std::chrono::steady_clock::now();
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
        const Rec rec{static_cast<float>(rel.x()), static_cast<float>(rel.y()),
                      static_cast<float>(rel.z()), with_i ? chunk.intensity[i] : 0.f,
                      static_cast<uint32_t>(next_index + i)};
        sl.blocks.back()->recs[sl.last_fill++] = rec;
        sl.cells |= uint64_t{1} << SubCellCode(rec, cells_per_m);
        sl.bounds.extend(p);
        ++sl.count;
        chunk_tiles[i] = last_slot;
      }
      WriteAll(map_fd, chunk_tiles.data(), n * sizeof(uint32_t), point_tiles_tmp);
      next_index += n;
      if (options.progress) {
        // On a terminal one line redrawn; in a log a line every 5 s and the last.
        const auto now = std::chrono::steady_clock::now();
        const bool last = next_index == header.point_count;
        if (tty || last || now - last_progress >= std::chrono::seconds(5)) {
          last_progress = now;
          std::fprintf(stderr, "%singest: read %llu / %llu points, %zu tiles%s", tty ? "\r" : "",
                       static_cast<unsigned long long>(next_index),
                       static_cast<unsigned long long>(header.point_count), slots.size(),
                       tty ? "" : "\n");
        }
      }
    }
  } catch (...) {
    queue.Abandon();
    producer.join();
    ::close(map_fd);
    throw;
  }
  producer.join();
  LIMNER_CHECK(::close(map_fd) == 0, point_tiles_tmp << ": close failed");
  if (options.progress && tty) std::fprintf(stderr, "\n");
  LIMNER_CHECK(next_index == header.point_count, map_path << ": read " << next_index
                                                          << " points but the header declares "
                                                          << header.point_count);
  result.points = next_index;
  result.read_seconds = Since(t0);
  const auto t1 = Clock::now();

  // ---- the split: final tiles nested in the read pass's ----
  const int level = ChooseSplitLevel(slots, options.max_tile_points);
  const int per_axis = 1 << level;
  const double fs = s / per_axis;  // final tile edge
  result.split_level = level;
  result.tile_size_m = fs;
  // Final tile ids: slot by slot, each slot's occupied cells in code order.
  std::vector<uint32_t> first_tile(slots.size() + 1, 0);
  std::vector<uint64_t> slot_cells(slots.size());
  for (size_t i = 0; i < slots.size(); ++i) {
    slot_cells[i] = level == 0 ? 1 : CellsAtLevel(slots[i].cells, level);
    first_tile[i + 1] = first_tile[i] + __builtin_popcountll(slot_cells[i]);
  }
  const size_t num_tiles = first_tile.back();
  result.tiles = num_tiles;
  auto final_key = [&](size_t slot, int cell) {
    const TileKey& k = slots[slot].key;
    return TileKey{k.x * per_axis + cell / (per_axis * per_axis),
                   k.y * per_axis + cell / per_axis % per_axis, k.z * per_axis + cell % per_axis};
  };
  auto rank_of = [&](size_t slot, int cell) {  // position among the slot's occupied cells
    return __builtin_popcountll(slot_cells[slot] & ((uint64_t{1} << cell) - 1));
  };
  // Per point of a split slot (in source order): its tile's rank in the
  // slot, so point_tiles.bin can be rewritten in one sequential pass.
  std::vector<std::vector<uint8_t>> ranks(level > 0 ? slots.size() : 0);

  // ---- pass 2: assemble tiles, LOD, index ----
  LodGeometry lod_geometry;
  if (num_tiles > 0) {
    TileKey lo = final_key(0, 0), hi = lo;
    for (size_t i = 0; i < slots.size(); ++i)
      for (int c = 0; c < per_axis * per_axis * per_axis; ++c) {
        if (!(slot_cells[i] >> c & 1)) continue;
        const TileKey k = final_key(i, c);
        lo = {std::min(lo.x, k.x), std::min(lo.y, k.y), std::min(lo.z, k.z)};
        hi = {std::max(hi.x, k.x), std::max(hi.y, k.y), std::max(hi.z, k.z)};
      }
    const int extent = std::max({hi.x - lo.x, hi.y - lo.y, hi.z - lo.z}) + 1;
    int depth = 0;
    while ((1 << depth) < extent) ++depth;
    lod_geometry.cube_origin = Eigen::Vector3d(lo.x * fs, lo.y * fs, lo.z * fs);
    lod_geometry.cube_size = fs * double(1 << depth);
    lod_geometry.tile_depth = depth;
    lod_geometry.grid = options.lod.grid;
  }
  std::unique_ptr<LodBuilder> lod;
  if (options.build_lod) lod = std::make_unique<LodBuilder>(dir, lod_geometry, options.lod);
  SpatialIndexBuilder index(fs, options.voxel_size_m);
  std::vector<TileInfo> infos(num_tiles);
  std::mutex max_mutex;
  // Writes one final tile and adds it to the LOD and the index.
  auto emit = [&](TileData& tile, const TileKey& key, const Eigen::AlignedBox3d& bounds) {
    TileInfo& info = infos[tile.id];
    info.id = tile.id;
    info.key = key;
    info.origin = tile.origin;
    info.bounds = bounds;
    info.point_count = tile.size();
    info.file = TileFileName(tile.id);
    WriteTileFile(dir + "/" + info.file + ".tmp", tile);
    if (lod) lod->AddTile(tile);
    index.AddTile(info, tile);
    std::lock_guard<std::mutex> lock(max_mutex);
    result.max_tile_points = std::max<size_t>(result.max_tile_points, tile.size());
  };
  ParallelFor(
      slots.size(), options.threads,
      [&](size_t b, size_t e) {
        for (size_t id = b; id < e; ++id) {
          Slot& sl = slots[id];
          // The slot's points in source order, relative to its corner.
          std::vector<Rec> recs(sl.count);
          size_t at = 0;
          if (sl.spilled > 0) {
            const std::string path = spill_dir + "/" + std::to_string(id) + ".spill";
            const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
            LIMNER_CHECK(fd >= 0, path << ": cannot open: " << std::strerror(errno));
            const size_t want = sl.spilled * sizeof(Rec);
            size_t done = 0;
            while (done < want) {
              const ssize_t r = ::read(fd, reinterpret_cast<char*>(recs.data()) + done,
                                       std::min<size_t>(want - done, size_t{1} << 26));
              LIMNER_CHECK(r > 0, path << ": short read");
              done += static_cast<size_t>(r);
            }
            ::close(fd);
            fs::remove(path);
            at = sl.spilled;
          }
          for (size_t k = 0; k < sl.blocks.size(); ++k) {
            const size_t m = k + 1 == sl.blocks.size() ? sl.last_fill : kBlockRecs;
            LIMNER_CHECK(at + m <= recs.size(), "tile " << id << ": more points than partitioned");
            std::memcpy(recs.data() + at, sl.blocks[k]->recs, m * sizeof(Rec));
            at += m;
            pool.Release(sl.blocks[k]);
          }
          sl.blocks.clear();
          LIMNER_CHECK(at == sl.count, "tile " << id << ": " << at << " points assembled, "
                                               << sl.count << " partitioned");
          const Eigen::Vector3d corner(sl.key.x * s, sl.key.y * s, sl.key.z * s);
          if (level == 0) {
            TileData tile;
            tile.id = first_tile[id];
            tile.origin = corner;
            tile.positions.resize(recs.size());
            tile.source_index.resize(recs.size());
            if (header.has_intensity) tile.intensity.resize(recs.size());
            for (size_t k = 0; k < recs.size(); ++k) {
              tile.positions[k] = Eigen::Vector3f(recs[k].x, recs[k].y, recs[k].z);
              tile.source_index[k] = recs[k].source_index;
              if (header.has_intensity) tile.intensity[k] = recs[k].intensity;
            }
            emit(tile, sl.key, sl.bounds);
            continue;
          }
          // Split: one tile per occupied cell, points keep source order.
          // Subtracting a multiple of fs from the float offsets is exact, so
          // every world position is the same as without the split.
          const int num_cells = __builtin_popcountll(slot_cells[id]);
          std::vector<uint8_t>& rank = ranks[id];
          rank.resize(recs.size());
          std::vector<size_t> counts(num_cells, 0);
          for (size_t k = 0; k < recs.size(); ++k) {
            const int cell = CoarserCell(SubCellCode(recs[k], cells_per_m), level);
            LIMNER_CHECK(slot_cells[id] >> cell & 1, "tile " << id << ": unrecorded cell");
            rank[k] = static_cast<uint8_t>(rank_of(id, cell));
            ++counts[rank[k]];
          }
          std::vector<TileData> tiles(num_cells);
          std::vector<Eigen::Vector3f> offset(num_cells);
          std::vector<TileKey> keys(num_cells);
          for (int c = 0, r = 0; c < per_axis * per_axis * per_axis; ++c) {
            if (!(slot_cells[id] >> c & 1)) continue;
            keys[r] = final_key(id, c);
            tiles[r].id = first_tile[id] + r;
            tiles[r].origin = Eigen::Vector3d(keys[r].x * fs, keys[r].y * fs, keys[r].z * fs);
            offset[r] = (tiles[r].origin - corner).cast<float>();
            tiles[r].positions.reserve(counts[r]);
            tiles[r].source_index.reserve(counts[r]);
            if (header.has_intensity) tiles[r].intensity.reserve(counts[r]);
            ++r;
          }
          for (size_t k = 0; k < recs.size(); ++k) {
            TileData& t = tiles[rank[k]];
            t.positions.push_back(Eigen::Vector3f(recs[k].x, recs[k].y, recs[k].z) -
                                  offset[rank[k]]);
            t.source_index.push_back(recs[k].source_index);
            if (header.has_intensity) t.intensity.push_back(recs[k].intensity);
          }
          std::vector<Rec>().swap(recs);
          for (int r = 0; r < num_cells; ++r) {
            Eigen::AlignedBox3d bounds;
            for (size_t k = 0; k < tiles[r].size(); ++k) bounds.extend(tiles[r].World(k));
            // Grown by the float rounding of the offsets, so the bounds hold
            // the input's positions too, as unsplit tiles' bounds do.
            const double ulp = s * std::ldexp(1.0, -23);
            bounds.min().array() -= ulp;
            bounds.max().array() += ulp;
            emit(tiles[r], keys[r], bounds);
            tiles[r] = TileData();
          }
        }
      },
      1);
  if (level > 0) {
    // point_tiles.bin named the read pass's slots; the j-th point of slot c
    // in source order is the slot's j-th point, so a cursor per slot maps it
    // to its final tile.
    const std::string remapped = point_tiles_tmp + ".split";
    const int in = ::open(point_tiles_tmp.c_str(), O_RDONLY | O_CLOEXEC);
    LIMNER_CHECK(in >= 0, point_tiles_tmp << ": cannot open: " << std::strerror(errno));
    const int out = ::open(remapped.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    LIMNER_CHECK(out >= 0, remapped << ": cannot create: " << std::strerror(errno));
    std::vector<size_t> cursor(slots.size(), 0);
    std::vector<uint32_t> window(size_t{1} << 20);
    for (uint64_t left = result.points; left > 0;) {
      const size_t m = std::min<uint64_t>(left, window.size());
      size_t done = 0;
      while (done < m * sizeof(uint32_t)) {
        const ssize_t r =
            ::read(in, reinterpret_cast<char*>(window.data()) + done, m * sizeof(uint32_t) - done);
        LIMNER_CHECK(r > 0, point_tiles_tmp << ": short read");
        done += static_cast<size_t>(r);
      }
      for (size_t k = 0; k < m; ++k) {
        const uint32_t slot = window[k];
        window[k] = first_tile[slot] + ranks[slot][cursor[slot]++];
      }
      WriteAll(out, window.data(), m * sizeof(uint32_t), remapped);
      left -= m;
    }
    ::close(in);
    LIMNER_CHECK(::close(out) == 0, remapped << ": close failed");
    fs::rename(remapped, point_tiles_tmp);
  }
  std::vector<std::vector<uint8_t>>().swap(ranks);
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
    std::snprintf(buf, sizeof(buf), "%.17g", fs);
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
