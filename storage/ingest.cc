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
#include "storage/store_layout.h"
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
  const StoreLayout layout(dir);
  fs::create_directories(dir);
  for (const std::string& sub :
       {layout.tiles_dir(), layout.spill_dir(), layout.lod_dir(), layout.normals_dir(),
        layout.candidates_dir(), layout.colors_dir()})
    fs::remove_all(sub);
  for (const std::string& f : {layout.point_tiles(), layout.point_tiles() + ".tmp", layout.index(),
                               layout.index() + ".tmp"})
    fs::remove(f);
  for (const std::string& sub : {layout.tiles_dir(), layout.spill_dir(), layout.lod_dir()})
    fs::create_directories(sub);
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

namespace {

// The final tiles the read pass's tiles are cut into (ChooseSplitLevel).
struct SplitPlan {
  int level = 0;
  int per_axis = 1;
  double tile_size = 0;              // final tile edge
  std::vector<uint32_t> first_tile;  // per slot (+1): the id of its first final tile
  std::vector<uint64_t> cells;       // per slot: its occupied cells at `level`
  size_t num_tiles() const { return first_tile.empty() ? 0 : first_tile.back(); }
};

// One ingest, a method per pass:
//   Begin -> ReadPass (stream, partition, spill) -> PlanSplit ->
//   AssembleTiles (tiles, LOD, index) -> RemapPointTiles -> MakeDurable ->
//   CommitCatalog.
class Ingester {
 public:
  Ingester(const std::string& map_path, const std::string& dir, const IngestOptions& options)
      : map_path_(map_path), dir_(dir), options_(options), s_(options.tile_size_m) {}

  IngestResult Run();

 private:
  void Begin();
  void ReadPass();
  void PartitionChunk(const PointCloud& chunk);
  void ReportReadProgress(bool tty);
  void SpillLargest();
  void PlanSplit();
  void AssembleTiles();
  std::vector<Rec> SlotRecords(size_t slot);
  void EmitUnsplit(size_t slot, const std::vector<Rec>& recs);
  void EmitSplit(size_t slot, std::vector<Rec> recs);
  void Emit(TileData& tile, const TileKey& key, const Eigen::AlignedBox3d& bounds);
  TileKey FinalKey(size_t slot, int cell) const;
  LodGeometry MakeLodGeometry() const;
  void RemapPointTiles();
  void MakeDurable();
  void CommitCatalog(const std::vector<LodNode>& nodes, const LodGeometry& lod_geometry);

  const std::string map_path_, dir_;
  const IngestOptions& options_;
  const double s_;  // tile edge of the read pass; the split may refine it
  const float cells_per_m_ = static_cast<float>(kSubCellsPerAxis / s_);
  // Tile indices of the read pass, then of the split (x 4), stay in int32.
  const double max_coordinate_ = s_ * double(1 << 28);
  const StoreLayout layout_{dir_};
  const std::string point_tiles_tmp_ = layout_.point_tiles() + ".tmp";
  IngestResult result_;
  std::unique_ptr<PointReader> reader_;
  MapHeader header_;
  std::unique_ptr<Database> db_;
  int map_fd_ = -1;
  std::vector<Slot> slots_;
  std::unordered_map<uint64_t, uint32_t> slot_of_;
  size_t max_blocks_ = 0;
  BlockPool pool_;
  uint64_t next_index_ = 0;
  std::vector<uint32_t> chunk_tiles_;
  uint64_t last_key_ = ~uint64_t{0};
  uint32_t last_slot_ = 0;
  Clock::time_point last_progress_ = Clock::now();
  SplitPlan plan_;
  // Per point of a split slot (in source order): its tile's rank in the
  // slot, so point_tiles.bin can be rewritten in one sequential pass.
  std::vector<std::vector<uint8_t>> ranks_;
  std::unique_ptr<LodBuilder> lod_;
  std::unique_ptr<SpatialIndexBuilder> index_;
  std::vector<TileInfo> infos_;
  std::mutex max_mutex_;
};

IngestResult Ingester::Run() {
  const auto t0 = Clock::now();
  Begin();
  ReadPass();
  result_.read_seconds = Since(t0);
  const auto t1 = Clock::now();
  PlanSplit();
  const LodGeometry lod_geometry = MakeLodGeometry();
  if (options_.build_lod) lod_ = std::make_unique<LodBuilder>(dir_, lod_geometry, options_.lod);
  index_ = std::make_unique<SpatialIndexBuilder>(plan_.tile_size, options_.voxel_size_m);
  AssembleTiles();
  if (plan_.level > 0) RemapPointTiles();
  std::vector<std::vector<uint8_t>>().swap(ranks_);
  std::vector<LodNode> nodes;
  if (lod_) nodes = lod_->Finish();
  result_.lod_nodes = nodes.size();
  result_.tiles_seconds = Since(t1);
  const auto t2 = Clock::now();
  MakeDurable();
  result_.sync_seconds = Since(t2);
  CommitCatalog(nodes, lod_geometry);
  fs::remove_all(layout_.spill_dir());
  result_.finalize_seconds = Since(t1);
  result_.seconds = Since(t0);
  return result_;
}

void Ingester::Begin() {
  // Open the input first: a bad path should not wipe an existing store.
  reader_ = OpenPointReader(map_path_);
  header_ = reader_->header();
  LIMNER_CHECK(
      header_.point_count < (uint64_t{1} << 32),
      map_path_ << ": " << header_.point_count << " points exceed the 2^32 source_index range");
  result_.has_intensity = header_.has_intensity;
  fs::create_directories(dir_);
  {
    const StoreStatus before = InspectStore(dir_);
    result_.restarted_incomplete = before.exists && before.state == "ingesting";
  }
  db_ = OpenTileCatalog(dir_);
  {
    Transaction tx(*db_);
    db_->Execute("DELETE FROM tiles; DELETE FROM lod_nodes;");
    SetMeta(*db_, "state", "ingesting");
    SetMeta(*db_, "source", fs::absolute(map_path_).string());
    SetMeta(*db_, "points", "0");
    tx.Commit();
  }
  ResetStoreDir(dir_);
  max_blocks_ = std::max<size_t>(1, (options_.buffer_mb << 20) / sizeof(Block));
}

// Pass 1: a reader thread parses chunks while this one partitions them into
// the per-tile buffers (spilling the largest when the bound is reached) and
// appends each point's tile to point_tiles.bin.tmp.
void Ingester::ReadPass() {
  map_fd_ = ::open(point_tiles_tmp_.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  LIMNER_CHECK(map_fd_ >= 0, point_tiles_tmp_ << ": cannot create: " << std::strerror(errno));
  ChunkQueue queue(2);
  std::thread producer([&] {
    try {
      for (;;) {
        PointCloud chunk;
        chunk.reserve(options_.chunk_points, header_.has_intensity, header_.has_timestamp);
        if (reader_->ReadChunk(options_.chunk_points, &chunk) == 0) break;
        queue.Push(std::move(chunk));
      }
      queue.Close();
    } catch (...) {
      queue.Close(std::current_exception());
    }
  });
  const bool tty = options_.progress && ::isatty(STDERR_FILENO);
  try {
    PointCloud chunk;
    while (queue.Pop(&chunk)) {
      PartitionChunk(chunk);
      if (options_.progress) ReportReadProgress(tty);
    }
  } catch (...) {
    queue.Abandon();
    producer.join();
    ::close(map_fd_);
    throw;
  }
  producer.join();
  LIMNER_CHECK(::close(map_fd_) == 0, point_tiles_tmp_ << ": close failed");
  if (options_.progress && tty) std::fprintf(stderr, "\n");
  LIMNER_CHECK(next_index_ == header_.point_count, map_path_ << ": read " << next_index_
                                                             << " points but the header declares "
                                                             << header_.point_count);
  result_.points = next_index_;
}

void Ingester::PartitionChunk(const PointCloud& chunk) {
  const size_t n = chunk.size();
  chunk_tiles_.resize(n);
  const bool with_i = chunk.has_intensity();
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Vector3d& p = chunk.positions[i];
    if (!(std::abs(p.x()) < max_coordinate_ && std::abs(p.y()) < max_coordinate_ &&
          std::abs(p.z()) < max_coordinate_))
      LIMNER_THROW(map_path_ << ": point " << next_index_ + i << " at (" << p.x() << ", " << p.y()
                             << ", " << p.z() << ") lies outside the +-" << max_coordinate_
                             << " m the tile grid spans: shift the map's origin");
    const TileKey key{static_cast<int32_t>(std::floor(p.x() / s_)),
                      static_cast<int32_t>(std::floor(p.y() / s_)),
                      static_cast<int32_t>(std::floor(p.z() / s_))};
    const uint64_t packed = PackTileKey(key);
    if (packed != last_key_) {
      auto [it, inserted] = slot_of_.try_emplace(packed, static_cast<uint32_t>(slots_.size()));
      if (inserted) {
        slots_.emplace_back();
        slots_.back().key = key;
      }
      last_key_ = packed;
      last_slot_ = it->second;
    }
    if (slots_[last_slot_].last_fill == kBlockRecs) {
      if (pool_.Exhausted(max_blocks_)) SpillLargest();
      slots_[last_slot_].blocks.push_back(pool_.Get());
      slots_[last_slot_].last_fill = 0;
    }
    Slot& sl = slots_[last_slot_];
    const Eigen::Vector3d origin(key.x * s_, key.y * s_, key.z * s_);
    const Eigen::Vector3d rel = p - origin;
    const Rec rec{static_cast<float>(rel.x()), static_cast<float>(rel.y()),
                  static_cast<float>(rel.z()), with_i ? chunk.intensity[i] : 0.f,
                  static_cast<uint32_t>(next_index_ + i)};
    sl.blocks.back()->recs[sl.last_fill++] = rec;
    sl.cells |= uint64_t{1} << SubCellCode(rec, cells_per_m_);
    sl.bounds.extend(p);
    ++sl.count;
    chunk_tiles_[i] = last_slot_;
  }
  WriteAll(map_fd_, chunk_tiles_.data(), n * sizeof(uint32_t), point_tiles_tmp_);
  next_index_ += n;
}

// On a terminal one line redrawn; in a log a line every 5 s and the last.
void Ingester::ReportReadProgress(bool tty) {
  const auto now = Clock::now();
  const bool last = next_index_ == header_.point_count;
  if (!(tty || last || now - last_progress_ >= std::chrono::seconds(5))) return;
  last_progress_ = now;
  std::fprintf(stderr, "%singest: read %llu / %llu points, %zu tiles%s", tty ? "\r" : "",
               static_cast<unsigned long long>(next_index_),
               static_cast<unsigned long long>(header_.point_count), slots_.size(),
               tty ? "" : "\n");
}

// Spills the largest buffers until a quarter of the blocks are free, so
// spills are few and large (sequential appends).
void Ingester::SpillLargest() {
  std::vector<uint32_t> order;
  size_t in_use = 0;
  for (uint32_t i = 0; i < slots_.size(); ++i) {
    if (slots_[i].blocks.empty()) continue;
    order.push_back(i);
    in_use += slots_[i].blocks.size();
  }
  std::sort(order.begin(), order.end(), [&](uint32_t a, uint32_t b) {
    return slots_[a].blocks.size() > slots_[b].blocks.size();
  });
  size_t freed = 0;
  for (uint32_t i : order) {
    if (freed * 4 >= in_use) break;
    Slot& sl = slots_[i];
    const std::string path = layout_.ingest_spill(i);
    const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
    LIMNER_CHECK(fd >= 0, path << ": cannot open: " << std::strerror(errno));
    const size_t n = sl.buffered();
    for (size_t k = 0; k < sl.blocks.size(); ++k) {
      const size_t m = k + 1 == sl.blocks.size() ? sl.last_fill : kBlockRecs;
      WriteAll(fd, sl.blocks[k]->recs, m * sizeof(Rec), path);
      pool_.Put(sl.blocks[k]);
    }
    ::close(fd);
    freed += sl.blocks.size();
    sl.blocks.clear();
    sl.last_fill = kBlockRecs;
    sl.spilled += n;
    result_.spilled_bytes += n * sizeof(Rec);
  }
}

// The split: final tiles nested in the read pass's. Final tile ids go slot
// by slot, each slot's occupied cells in code order.
void Ingester::PlanSplit() {
  plan_.level = ChooseSplitLevel(slots_, options_.max_tile_points);
  plan_.per_axis = 1 << plan_.level;
  plan_.tile_size = s_ / plan_.per_axis;
  result_.split_level = plan_.level;
  result_.tile_size_m = plan_.tile_size;
  plan_.first_tile.assign(slots_.size() + 1, 0);
  plan_.cells.resize(slots_.size());
  for (size_t i = 0; i < slots_.size(); ++i) {
    plan_.cells[i] = plan_.level == 0 ? 1 : CellsAtLevel(slots_[i].cells, plan_.level);
    plan_.first_tile[i + 1] = plan_.first_tile[i] + __builtin_popcountll(plan_.cells[i]);
  }
  result_.tiles = plan_.num_tiles();
  ranks_.resize(plan_.level > 0 ? slots_.size() : 0);
  infos_.resize(plan_.num_tiles());
}

TileKey Ingester::FinalKey(size_t slot, int cell) const {
  const TileKey& k = slots_[slot].key;
  const int n = plan_.per_axis;
  return TileKey{k.x * n + cell / (n * n), k.y * n + cell / n % n, k.z * n + cell % n};
}

// The LOD cube: the final tiles' key range, rounded up to a power of two.
LodGeometry Ingester::MakeLodGeometry() const {
  LodGeometry g;
  if (plan_.num_tiles() == 0) return g;
  const int n = plan_.per_axis;
  TileKey lo = FinalKey(0, 0), hi = lo;
  for (size_t i = 0; i < slots_.size(); ++i)
    for (int c = 0; c < n * n * n; ++c) {
      if (!(plan_.cells[i] >> c & 1)) continue;
      const TileKey k = FinalKey(i, c);
      lo = {std::min(lo.x, k.x), std::min(lo.y, k.y), std::min(lo.z, k.z)};
      hi = {std::max(hi.x, k.x), std::max(hi.y, k.y), std::max(hi.z, k.z)};
    }
  const int extent = std::max({hi.x - lo.x, hi.y - lo.y, hi.z - lo.z}) + 1;
  int depth = 0;
  while ((1 << depth) < extent) ++depth;
  const double fs = plan_.tile_size;
  g.cube_origin = Eigen::Vector3d(lo.x * fs, lo.y * fs, lo.z * fs);
  g.cube_size = fs * double(1 << depth);
  g.tile_depth = depth;
  g.grid = options_.lod.grid;
  return g;
}

// Pass 2: each slot's points assembled (spill + buffers), written as one
// tile or cut into its final tiles, each added to the LOD and the index.
void Ingester::AssembleTiles() {
  ParallelFor(
      slots_.size(), options_.threads,
      [&](size_t b, size_t e) {
        for (size_t id = b; id < e; ++id) {
          std::vector<Rec> recs = SlotRecords(id);
          if (plan_.level == 0)
            EmitUnsplit(id, recs);
          else
            EmitSplit(id, std::move(recs));
        }
      },
      1);
}

// The slot's points in source order, relative to its corner: its spill
// file (removed) then its buffered blocks (released).
std::vector<Rec> Ingester::SlotRecords(size_t id) {
  Slot& sl = slots_[id];
  std::vector<Rec> recs(sl.count);
  size_t at = 0;
  if (sl.spilled > 0) {
    const std::string path = layout_.ingest_spill(id);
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
    pool_.Release(sl.blocks[k]);
  }
  sl.blocks.clear();
  LIMNER_CHECK(at == sl.count,
               "tile " << id << ": " << at << " points assembled, " << sl.count << " partitioned");
  return recs;
}

void Ingester::EmitUnsplit(size_t id, const std::vector<Rec>& recs) {
  const Slot& sl = slots_[id];
  TileData tile;
  tile.id = plan_.first_tile[id];
  tile.origin = Eigen::Vector3d(sl.key.x * s_, sl.key.y * s_, sl.key.z * s_);
  tile.positions.resize(recs.size());
  tile.source_index.resize(recs.size());
  if (header_.has_intensity) tile.intensity.resize(recs.size());
  for (size_t k = 0; k < recs.size(); ++k) {
    tile.positions[k] = Eigen::Vector3f(recs[k].x, recs[k].y, recs[k].z);
    tile.source_index[k] = recs[k].source_index;
    if (header_.has_intensity) tile.intensity[k] = recs[k].intensity;
  }
  Emit(tile, sl.key, sl.bounds);
}

// One tile per occupied cell, points keep source order. Subtracting a
// multiple of the final tile edge from the float offsets is exact, so every
// world position is the same as without the split.
void Ingester::EmitSplit(size_t id, std::vector<Rec> recs) {
  const Slot& sl = slots_[id];
  const uint64_t cells = plan_.cells[id];
  const int num_cells = __builtin_popcountll(cells);
  std::vector<uint8_t>& rank = ranks_[id];
  rank.resize(recs.size());
  std::vector<size_t> counts(num_cells, 0);
  for (size_t k = 0; k < recs.size(); ++k) {
    const int cell = CoarserCell(SubCellCode(recs[k], cells_per_m_), plan_.level);
    LIMNER_CHECK(cells >> cell & 1, "tile " << id << ": unrecorded cell");
    // Position among the slot's occupied cells.
    rank[k] = static_cast<uint8_t>(__builtin_popcountll(cells & ((uint64_t{1} << cell) - 1)));
    ++counts[rank[k]];
  }
  const Eigen::Vector3d corner(sl.key.x * s_, sl.key.y * s_, sl.key.z * s_);
  const double fs = plan_.tile_size;
  const int n = plan_.per_axis;
  std::vector<TileData> tiles(num_cells);
  std::vector<Eigen::Vector3f> offset(num_cells);
  std::vector<TileKey> keys(num_cells);
  for (int c = 0, r = 0; c < n * n * n; ++c) {
    if (!(cells >> c & 1)) continue;
    keys[r] = FinalKey(id, c);
    tiles[r].id = plan_.first_tile[id] + r;
    tiles[r].origin = Eigen::Vector3d(keys[r].x * fs, keys[r].y * fs, keys[r].z * fs);
    offset[r] = (tiles[r].origin - corner).cast<float>();
    tiles[r].positions.reserve(counts[r]);
    tiles[r].source_index.reserve(counts[r]);
    if (header_.has_intensity) tiles[r].intensity.reserve(counts[r]);
    ++r;
  }
  for (size_t k = 0; k < recs.size(); ++k) {
    TileData& t = tiles[rank[k]];
    t.positions.push_back(Eigen::Vector3f(recs[k].x, recs[k].y, recs[k].z) - offset[rank[k]]);
    t.source_index.push_back(recs[k].source_index);
    if (header_.has_intensity) t.intensity.push_back(recs[k].intensity);
  }
  std::vector<Rec>().swap(recs);
  for (int r = 0; r < num_cells; ++r) {
    Eigen::AlignedBox3d bounds;
    for (size_t k = 0; k < tiles[r].size(); ++k) bounds.extend(tiles[r].World(k));
    // Grown by the float rounding of the offsets, so the bounds hold the
    // input's positions too, as unsplit tiles' bounds do.
    const double ulp = s_ * std::ldexp(1.0, -23);
    bounds.min().array() -= ulp;
    bounds.max().array() += ulp;
    Emit(tiles[r], keys[r], bounds);
    tiles[r] = TileData();
  }
}

// Writes one final tile (as a temporary) and adds it to the LOD and the index.
void Ingester::Emit(TileData& tile, const TileKey& key, const Eigen::AlignedBox3d& bounds) {
  TileInfo& info = infos_[tile.id];
  info.id = tile.id;
  info.key = key;
  info.origin = tile.origin;
  info.bounds = bounds;
  info.point_count = tile.size();
  info.file = TileFileName(tile.id);
  WriteTileFile(layout_.tile_file(info.file) + ".tmp", tile);
  if (lod_) lod_->AddTile(tile);
  index_->AddTile(info, tile);
  std::lock_guard<std::mutex> lock(max_mutex_);
  result_.max_tile_points = std::max<size_t>(result_.max_tile_points, tile.size());
}

// point_tiles.bin named the read pass's slots; the j-th point of slot c in
// source order is the slot's j-th point, so a cursor per slot maps it to
// its final tile.
void Ingester::RemapPointTiles() {
  const std::string remapped = point_tiles_tmp_ + ".split";
  const int in = ::open(point_tiles_tmp_.c_str(), O_RDONLY | O_CLOEXEC);
  LIMNER_CHECK(in >= 0, point_tiles_tmp_ << ": cannot open: " << std::strerror(errno));
  const int out = ::open(remapped.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  LIMNER_CHECK(out >= 0, remapped << ": cannot create: " << std::strerror(errno));
  std::vector<size_t> cursor(slots_.size(), 0);
  std::vector<uint32_t> window(size_t{1} << 20);
  for (uint64_t left = result_.points; left > 0;) {
    const size_t m = std::min<uint64_t>(left, window.size());
    size_t done = 0;
    while (done < m * sizeof(uint32_t)) {
      const ssize_t r =
          ::read(in, reinterpret_cast<char*>(window.data()) + done, m * sizeof(uint32_t) - done);
      LIMNER_CHECK(r > 0, point_tiles_tmp_ << ": short read");
      done += static_cast<size_t>(r);
    }
    for (size_t k = 0; k < m; ++k) {
      const uint32_t slot = window[k];
      window[k] = plan_.first_tile[slot] + ranks_[slot][cursor[slot]++];
    }
    WriteAll(out, window.data(), m * sizeof(uint32_t), remapped);
    left -= m;
  }
  ::close(in);
  LIMNER_CHECK(::close(out) == 0, remapped << ": close failed");
  fs::rename(remapped, point_tiles_tmp_);
}

// One filesystem-wide sync makes every tile temporary durable at once (an
// fsync per tile would cost a device flush per file), then the renames.
void Ingester::MakeDurable() {
  const int fd = ::open(dir_.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  LIMNER_CHECK(fd >= 0, dir_ << ": cannot open: " << std::strerror(errno));
  const int rc = ::syncfs(fd);
  ::close(fd);
  LIMNER_CHECK(rc == 0, dir_ << ": syncfs failed: " << std::strerror(errno));
  for (const TileInfo& info : infos_)
    fs::rename(layout_.tile_file(info.file) + ".tmp", layout_.tile_file(info.file));
  fs::rename(point_tiles_tmp_, layout_.point_tiles());
  index_->Write(layout_.index());
  FsyncPath(layout_.tiles_dir());
  FsyncPath(dir_);
}

// The one transaction that records every tile and says "complete".
void Ingester::CommitCatalog(const std::vector<LodNode>& nodes, const LodGeometry& lod_geometry) {
  Transaction tx(*db_);
  Statement ins(*db_,
                "INSERT INTO tiles (id, kx, ky, kz, ox, oy, oz, min_x, min_y, min_z, max_x,"
                " max_y, max_z, point_count, file, bytes) VALUES"
                " (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16)");
  for (const TileInfo& t : infos_) {
    const uint64_t bytes = 56 + t.point_count * (header_.has_intensity ? 20 : 16) + 8;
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
  if (lod_) WriteLodNodes(*db_, lod_geometry, nodes);
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%.17g", plan_.tile_size);
  SetMeta(*db_, "tile_size", buf);
  std::snprintf(buf, sizeof(buf), "%.17g", options_.voxel_size_m);
  SetMeta(*db_, "voxel_size", buf);
  SetMeta(*db_, "points", std::to_string(result_.points));
  SetMeta(*db_, "has_intensity", header_.has_intensity ? "1" : "0");
  SetMeta(*db_, "lod", lod_ ? "1" : "0");
  SetMeta(*db_, "state", "complete");
  tx.Commit();
}

}  // namespace

IngestResult IngestMap(const std::string& map_path, const std::string& dir,
                       const IngestOptions& options) {
  options.Validate();
  return Ingester(map_path, dir, options).Run();
}

}  // namespace limner::storage
