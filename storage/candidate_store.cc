#include "storage/candidate_store.h"

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>

#include "engine/core/check.h"
#include "engine/core/parallel.h"
#include "engine/io/atomic_file.h"
#include "storage/store_layout.h"
#include "storage/tile_cache.h"
#include "storage/tile_store.h"

namespace limner::storage {
namespace fs = std::filesystem;
namespace {

constexpr char kBlockMagic[8] = {'L', 'M', 'C', 'A', 'N', 'D', '1', '\0'};
constexpr char kStateMagic[8] = {'L', 'M', 'M', 'R', 'G', 'S', '1', '\0'};

#pragma pack(push, 1)
struct BlockHeader {
  char magic[8];
  uint32_t tile;
  uint16_t image;
  uint16_t per_candidate_reprojection;  // 1 when the errors differ within the image
  uint64_t count;
  float reprojection_px;
  uint32_t reserved;
};
struct PackedCandidate {
  uint32_t index;  // within the tile
  uint8_t flags;
  uint8_t rgb[3];
  float u, v;
  uint16_t incidence_cdeg;
  float range_m;
  float score;
};
#pragma pack(pop)
static_assert(sizeof(PackedCandidate) == 26, "packed candidate layout");
static_assert(sizeof(BlockHeader) == 32, "block header layout");

std::string BlockDir(const TileStore& s, uint32_t tile) { return s.layout().candidate_dir(tile); }
std::string BlockPath(const TileStore& s, uint32_t tile, uint16_t image) {
  return s.layout().candidate_block(tile, image);
}
std::string ColorsPath(const TileStore& s, uint32_t tile) { return s.layout().colors(tile); }
std::string StatePath(const TileStore& s) { return s.layout().colors_state(); }

std::string ReadAll(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  LIMNER_CHECK(in, path << ": cannot open");
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

Candidate Unpack(const PackedCandidate& p, uint32_t source_index, uint16_t image, float reproj) {
  Candidate c{};
  c.point = source_index;
  c.image = image;
  c.flags = p.flags;
  std::memcpy(c.rgb, p.rgb, 3);
  c.u = p.u;
  c.v = p.v;
  c.incidence_deg = p.incidence_cdeg / 100.0f;
  c.range_m = p.range_m;
  c.reprojection_px = reproj;
  c.score = p.score;
  return c;
}

// A whole block in memory, checked; candidates with point = tile index.
struct Block {
  BlockHeader header{};
  std::vector<PackedCandidate> packed;
  std::vector<float> reprojection;  // only when per_candidate_reprojection
};

Block ReadBlock(const std::string& path) {
  const std::string buf = ReadAll(path);
  Block b;
  LIMNER_CHECK(buf.size() >= sizeof(BlockHeader) + 8, path << ": truncated candidate block");
  std::memcpy(&b.header, buf.data(), sizeof(BlockHeader));
  LIMNER_CHECK(std::memcmp(b.header.magic, kBlockMagic, 8) == 0, path << ": not a candidate block");
  const size_t n = b.header.count;
  const size_t expect = sizeof(BlockHeader) + n * sizeof(PackedCandidate) +
                        (b.header.per_candidate_reprojection ? n * 4 : 0) + 8;
  LIMNER_CHECK(buf.size() == expect, path << ": size does not match its " << n << " candidates");
  uint64_t sum;
  std::memcpy(&sum, buf.data() + buf.size() - 8, 8);
  LIMNER_CHECK(sum == Checksum64(buf.data(), buf.size() - 8), path << ": checksum mismatch");
  b.packed.resize(n);
  std::memcpy(b.packed.data(), buf.data() + sizeof(BlockHeader), n * sizeof(PackedCandidate));
  if (b.header.per_candidate_reprojection) {
    b.reprojection.resize(n);
    std::memcpy(b.reprojection.data(),
                buf.data() + sizeof(BlockHeader) + n * sizeof(PackedCandidate), n * 4);
  }
  return b;
}

std::string MergedBuffer(const MergedTileColors& m) {
  std::string buf;
  const uint64_t n = m.size();
  buf.append(reinterpret_cast<const char*>(&n), 8);
  buf.append(reinterpret_cast<const char*>(m.rgb.data()), n * 3);
  buf.append(reinterpret_cast<const char*>(m.image_id.data()), n * 4);
  buf.append(reinterpret_cast<const char*>(m.score.data()), n * 4);
  const uint64_t sum = Checksum64(buf.data(), buf.size());
  buf.append(reinterpret_cast<const char*>(&sum), 8);
  return buf;
}

}  // namespace

void CandidateStore::WriteFile(const std::string& path, const std::string& content) const {
  if (sync_each_write_)
    WriteFileAtomically(path, content);
  else
    WriteFileRenamed(path, content);
}

CandidateStore::CandidateStore(const TileStore& store, TileCache* cache)
    : store_(store), cache_(cache) {
  fs::create_directories(store.layout().candidates_dir());
  fs::create_directories(store.layout().colors_dir());
}

std::vector<uint16_t> CandidateStore::ImagesOf(uint32_t tile) const {
  std::vector<uint16_t> images;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(BlockDir(store_, tile), ec)) {
    if (e.path().extension() != ".blk") continue;  // skips temporaries of a killed write
    images.push_back(static_cast<uint16_t>(std::stoi(e.path().stem().string())));
  }
  std::sort(images.begin(), images.end());
  return images;
}

AddImageResult CandidateStore::AddImage(uint16_t image, const CandidateList& candidates,
                                        const CandidateMergeOptions& merge) {
  const auto t0 = std::chrono::steady_clock::now();
  LIMNER_CHECK(merge.gains.empty() || image < merge.gains.size(),
               "no exposure gain for image " << image);
  std::vector<uint32_t> touched;
  AddImageResult r = WriteBlocks(image, candidates, /*append=*/false, &touched);
  for (uint32_t t : touched) MergeTile(t, merge);
  WriteMergeState(merge);
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return r;
}

AddImageResult CandidateStore::WriteImageBlocks(uint16_t image, const CandidateList& candidates,
                                                bool append) {
  const auto t0 = std::chrono::steady_clock::now();
  std::vector<uint32_t> touched;
  AddImageResult r = WriteBlocks(image, candidates, append, &touched);
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return r;
}

AddImageResult CandidateStore::WriteBlocks(uint16_t image, const CandidateList& candidates,
                                           bool append, std::vector<uint32_t>* touched_out) {
  AddImageResult r;
  // Group by tile through the point -> tile map, keeping source order. The
  // map is read in ascending windows (TilesOf), not through its mmap, so a
  // job's scattered points do not pull the whole map's pages into memory.
  std::vector<uint32_t> points(candidates.size());
  for (uint32_t k = 0; k < candidates.size(); ++k) {
    LIMNER_CHECK(candidates[k].image == image,
                 "candidate " << k << " names image " << candidates[k].image << ", not " << image);
    points[k] = candidates[k].point;
  }
  std::vector<uint32_t> tiles_of;
  store_.TilesOf(points, &tiles_of);
  std::vector<std::pair<uint32_t, uint32_t>> order;  // (tile, position in candidates)
  order.reserve(candidates.size());
  for (uint32_t k = 0; k < candidates.size(); ++k) order.emplace_back(tiles_of[k], k);
  std::vector<uint32_t>().swap(points);
  std::vector<uint32_t>().swap(tiles_of);
  std::sort(order.begin(), order.end());
  std::vector<uint32_t>& touched = *touched_out;
  touched.clear();
  for (size_t b = 0; b < order.size();) {
    const uint32_t tile_id = order[b].first;
    size_t e = b;
    while (e < order.size() && order[e].first == tile_id) ++e;
    const auto tile = cache_->Get(tile_id);
    Block blk;
    std::memcpy(blk.header.magic, kBlockMagic, 8);
    blk.header.tile = tile_id;
    blk.header.image = image;
    blk.header.count = e - b;
    blk.header.reprojection_px = candidates[order[b].second].reprojection_px;
    for (size_t k = b; k < e; ++k) {
      const Candidate& c = candidates[order[k].second];
      const int64_t index = tile->Find(c.point);
      LIMNER_CHECK(index >= 0, "point " << c.point << " is not in tile " << tile_id);
      PackedCandidate p{};
      p.index = static_cast<uint32_t>(index);
      p.flags = c.flags;
      std::memcpy(p.rgb, c.rgb, 3);
      p.u = c.u;
      p.v = c.v;
      p.incidence_cdeg =
          static_cast<uint16_t>(std::clamp(std::lround(c.incidence_deg * 100.0f), 0L, 65535L));
      p.range_m = c.range_m;
      p.score = c.score;
      blk.packed.push_back(p);
      blk.reprojection.push_back(c.reprojection_px);
      if (c.reprojection_px != blk.header.reprojection_px)
        blk.header.per_candidate_reprojection = 1;
    }
    if (append && fs::exists(BlockPath(store_, tile_id, image))) {
      // The earlier chunks' candidates of this tile come first, as they
      // would in one list: the block is the same as from a single call.
      Block old = ReadBlock(BlockPath(store_, tile_id, image));
      if (old.reprojection.empty())
        old.reprojection.assign(old.packed.size(), old.header.reprojection_px);
      old.packed.insert(old.packed.end(), blk.packed.begin(), blk.packed.end());
      old.reprojection.insert(old.reprojection.end(), blk.reprojection.begin(),
                              blk.reprojection.end());
      blk.packed.swap(old.packed);
      blk.reprojection.swap(old.reprojection);
      blk.header.reprojection_px = old.header.reprojection_px;
      blk.header.count = blk.packed.size();
      blk.header.per_candidate_reprojection = 0;
      for (float e : blk.reprojection)
        if (e != blk.header.reprojection_px) blk.header.per_candidate_reprojection = 1;
    }
    // Sorted by point (stable: one candidate per point and image is the
    // engine's rule, but do not depend on it) for binary-searched lookups.
    std::vector<size_t> perm(blk.packed.size());
    for (size_t k = 0; k < perm.size(); ++k) perm[k] = k;
    std::stable_sort(perm.begin(), perm.end(),
                     [&](size_t a, size_t c) { return blk.packed[a].index < blk.packed[c].index; });
    std::string buf(reinterpret_cast<const char*>(&blk.header), sizeof(BlockHeader));
    for (size_t k : perm)
      buf.append(reinterpret_cast<const char*>(&blk.packed[k]), sizeof(PackedCandidate));
    if (blk.header.per_candidate_reprojection)
      for (size_t k : perm) buf.append(reinterpret_cast<const char*>(&blk.reprojection[k]), 4);
    const uint64_t sum = Checksum64(buf.data(), buf.size());
    buf.append(reinterpret_cast<const char*>(&sum), 8);
    fs::create_directories(BlockDir(store_, tile_id));
    WriteFile(BlockPath(store_, tile_id, image), buf);
    touched.push_back(tile_id);
    r.candidates += e - b;
    b = e;
  }
  // A re-run of the job may see fewer tiles: its old blocks elsewhere go.
  for (const TileInfo& t : append ? std::vector<TileInfo>{} : store_.tiles()) {
    if (std::binary_search(touched.begin(), touched.end(), t.id)) continue;
    if (fs::remove(BlockPath(store_, t.id, image)))
      touched.insert(std::upper_bound(touched.begin(), touched.end(), t.id), t.id);
  }
  r.tiles_touched = touched.size();
  return r;
}

void CandidateStore::Clear() {
  const StoreLayout layout = store_.layout();
  for (const std::string& dir : {layout.candidates_dir(), layout.colors_dir()}) {
    std::error_code ec;
    fs::remove_all(dir, ec);
    LIMNER_CHECK(!ec, dir << ": cannot remove: " << ec.message());
    fs::create_directories(dir);
  }
}

std::vector<CandidateList> CandidateStore::ReadTileCandidates(uint32_t tile_id) const {
  const std::vector<uint16_t> images = ImagesOf(tile_id);
  std::vector<CandidateList> per_image(images.empty() ? 0 : images.back() + 1u);
  for (uint16_t im : images) {
    const Block blk = ReadBlock(BlockPath(store_, tile_id, im));
    CandidateList& list = per_image[im];
    list.resize(blk.packed.size());
    for (size_t k = 0; k < blk.packed.size(); ++k)
      list[k] = Unpack(blk.packed[k], blk.packed[k].index, im,
                       blk.reprojection.empty() ? blk.header.reprojection_px : blk.reprojection[k]);
  }
  return per_image;
}

MergedColors CandidateStore::MergeTileColors(uint32_t tile_id,
                                             const CandidateMergeOptions& merge) const {
  const TileInfo& info = store_.tile(tile_id);
  // The engine's merge on the tile: candidates name tile indices here.
  std::vector<CandidateList> per_image = ReadTileCandidates(tile_id);
  LIMNER_CHECK(merge.gains.empty() || per_image.size() <= merge.gains.size(),
               "no exposure gain for image " << per_image.size() - 1);
  per_image.resize(std::max(per_image.size(), merge.gains.size()));
  return MergeCandidates(info.point_count, per_image, merge.gains, merge.mode);
}

void CandidateStore::MergeTile(uint32_t tile_id, const CandidateMergeOptions& merge) const {
  MergedColors m = MergeTileColors(tile_id, merge);
  MergedTileColors out;
  out.rgb = std::move(m.rgb);
  out.image_id = std::move(m.image_id);
  out.score = std::move(m.score);
  WriteFile(ColorsPath(store_, tile_id), MergedBuffer(out));
}

void CandidateStore::WriteMergeState(const CandidateMergeOptions& merge) {
  std::string buf(kStateMagic, 8);
  const uint32_t mode = static_cast<uint32_t>(merge.mode);
  const uint32_t n = static_cast<uint32_t>(merge.gains.size());
  buf.append(reinterpret_cast<const char*>(&mode), 4);
  buf.append(reinterpret_cast<const char*>(&n), 4);
  buf.append(reinterpret_cast<const char*>(merge.gains.data()), n * sizeof(float));
  const uint64_t sum = Checksum64(buf.data(), buf.size());
  buf.append(reinterpret_cast<const char*>(&sum), 8);
  WriteFile(StatePath(store_), buf);
}

MergedTileColors CandidateStore::ReadMerged(uint32_t tile_id, MergeMode mode) const {
  // The state file is re-read on every call (a few bytes): another instance
  // (the daemon's merge job) may have re-merged since.
  CandidateMergeOptions merge;
  bool stored = false;
  const std::string path = StatePath(store_);
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd >= 0) {
    std::string buf;
    char chunk[4096];
    ssize_t got;
    while ((got = ::read(fd, chunk, sizeof(chunk))) > 0) buf.append(chunk, size_t(got));
    ::close(fd);
    LIMNER_CHECK(buf.size() >= 24 && std::memcmp(buf.data(), kStateMagic, 8) == 0,
                 path << ": not a merge state file");
    uint32_t m = 0, n = 0;
    std::memcpy(&m, buf.data() + 8, 4);
    std::memcpy(&n, buf.data() + 12, 4);
    LIMNER_CHECK(buf.size() == 16 + size_t{n} * 4 + 8 && m <= 2,
                 path << ": size does not match its " << n << " gains");
    uint64_t sum;
    std::memcpy(&sum, buf.data() + buf.size() - 8, 8);
    LIMNER_CHECK(sum == Checksum64(buf.data(), buf.size() - 8), path << ": checksum mismatch");
    merge.gains.resize(n);
    std::memcpy(merge.gains.data(), buf.data() + 16, size_t{n} * 4);
    stored = static_cast<MergeMode>(m) == mode;
  }
  if (stored) return ReadMerged(tile_id);
  merge.mode = mode;
  MergedColors m = MergeTileColors(tile_id, merge);
  MergedTileColors out;
  out.rgb = std::move(m.rgb);
  out.image_id = std::move(m.image_id);
  out.score = std::move(m.score);
  return out;
}

size_t CandidateStore::Remerge(const CandidateMergeOptions& merge) {
  // While tiles are rewritten their stored mode is mixed: without a state
  // file, ReadMerged(tile, mode) merges from the blocks until the end.
  std::error_code ec;
  fs::remove(StatePath(store_), ec);
  std::vector<uint32_t> tiles;
  for (const TileInfo& t : store_.tiles())
    if (!ImagesOf(t.id).empty()) tiles.push_back(t.id);
  ParallelFor(
      tiles.size(), merge.threads,
      [&](size_t b, size_t e) {
        for (size_t k = b; k < e; ++k) MergeTile(tiles[k], merge);
      },
      1);
  WriteMergeState(merge);
  return tiles.size();
}

MergedTileColors CandidateStore::ReadMerged(uint32_t tile_id) const {
  const TileInfo& info = store_.tile(tile_id);
  MergedTileColors m;
  const size_t n = info.point_count;
  const std::string path = ColorsPath(store_, tile_id);
  if (!fs::exists(path)) {
    m.rgb.assign(n, Rgb{0, 0, 0});
    m.image_id.assign(n, -1);
    m.score.assign(n, 0.f);
    return m;
  }
  const std::string buf = ReadAll(path);
  LIMNER_CHECK(buf.size() == 8 + n * 11 + 8, path << ": size does not match tile " << tile_id);
  uint64_t sum;
  std::memcpy(&sum, buf.data() + buf.size() - 8, 8);
  LIMNER_CHECK(sum == Checksum64(buf.data(), buf.size() - 8), path << ": checksum mismatch");
  m.rgb.resize(n);
  m.image_id.resize(n);
  m.score.resize(n);
  std::memcpy(m.rgb.data(), buf.data() + 8, n * 3);
  std::memcpy(m.image_id.data(), buf.data() + 8 + n * 3, n * 4);
  std::memcpy(m.score.data(), buf.data() + 8 + n * 7, n * 4);
  return m;
}

Provenance CandidateStore::Lookup(uint32_t source_index) const {
  Provenance p;
  p.source_index = source_index;
  p.tile = store_.TileOf(source_index);
  const auto tile = cache_->Get(p.tile);
  const int64_t index = tile->Find(source_index);
  LIMNER_CHECK(index >= 0, "source_index " << source_index << " missing from tile " << p.tile);
  p.index = static_cast<uint32_t>(index);
  p.position = tile->World(p.index);
  // Binary search in each block file with pread: a lookup reads a few
  // hundred bytes per image, however large the tile's blocks are.
  for (uint16_t im : ImagesOf(p.tile)) {
    const std::string path = BlockPath(store_, p.tile, im);
    const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
    LIMNER_CHECK(fd >= 0, path << ": cannot open");
    BlockHeader h;
    if (::pread(fd, &h, sizeof(h), 0) != static_cast<ssize_t>(sizeof(h)) ||
        std::memcmp(h.magic, kBlockMagic, 8) != 0) {
      ::close(fd);
      LIMNER_THROW(path << ": not a candidate block");
    }
    auto at = [&](uint64_t k) {
      PackedCandidate c;
      const off_t off = static_cast<off_t>(sizeof(h) + k * sizeof(PackedCandidate));
      LIMNER_CHECK(::pread(fd, &c, sizeof(c), off) == static_cast<ssize_t>(sizeof(c)),
                   path << ": short read");
      return c;
    };
    uint64_t lo = 0, hi = h.count;
    while (lo < hi) {
      const uint64_t mid = (lo + hi) / 2;
      if (at(mid).index < p.index)
        lo = mid + 1;
      else
        hi = mid;
    }
    for (uint64_t k = lo; k < h.count; ++k) {
      const PackedCandidate c = at(k);
      if (c.index != p.index) break;
      float reproj = h.reprojection_px;
      if (h.per_candidate_reprojection) {
        const off_t off = static_cast<off_t>(sizeof(h) + h.count * sizeof(PackedCandidate) + k * 4);
        LIMNER_CHECK(::pread(fd, &reproj, 4, off) == 4, path << ": short read");
      }
      p.candidates.push_back(Unpack(c, source_index, im, reproj));
    }
    ::close(fd);
  }
  const std::string colors = ColorsPath(store_, p.tile);
  if (fs::exists(colors)) {
    const int fd = ::open(colors.c_str(), O_RDONLY | O_CLOEXEC);
    LIMNER_CHECK(fd >= 0, colors << ": cannot open");
    const uint64_t n = tile->size();
    bool ok = ::pread(fd, p.rgb.data(), 3, static_cast<off_t>(8 + p.index * 3)) == 3;
    ok = ok && ::pread(fd, &p.chosen_image, 4, static_cast<off_t>(8 + n * 3 + p.index * 4)) == 4;
    ok = ok && ::pread(fd, &p.score, 4, static_cast<off_t>(8 + n * 7 + p.index * 4)) == 4;
    ::close(fd);
    LIMNER_CHECK(ok, colors << ": short read");
  }
  return p;
}

}  // namespace limner::storage
