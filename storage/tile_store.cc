#include "storage/tile_store.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>

#include "engine/core/check.h"
#include "storage/store_layout.h"
#include "storage/tile_catalog.h"

namespace limner::storage {
namespace {

// Tile file: a fixed header, then the arrays (structure of arrays, so a
// reader can take one attribute without parsing), then a checksum of all the
// bytes before it. A torn or truncated file fails the checksum.
constexpr char kTileMagic[8] = {'L', 'M', 'T', 'I', 'L', 'E', '1', '\0'};
constexpr uint32_t kTileFlagIntensity = 1;

#pragma pack(push, 1)
struct TileHeader {
  char magic[8];
  uint32_t version;
  uint32_t flags;
  uint64_t count;
  double origin[3];
  uint32_t id;
  uint32_t reserved;
};
#pragma pack(pop)
static_assert(sizeof(TileHeader) == 56, "tile header layout");

std::string ReadWholeFile(const std::string& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  LIMNER_CHECK(fd >= 0, path << ": cannot open: " << std::strerror(errno));
  struct stat st {};
  ::fstat(fd, &st);
  std::string data(static_cast<size_t>(st.st_size), '\0');
  size_t done = 0;
  while (done < data.size()) {
    const ssize_t n = ::read(fd, data.data() + done, data.size() - done);
    if (n <= 0) {
      ::close(fd);
      LIMNER_THROW(path << ": read failed at byte " << done);
    }
    done += static_cast<size_t>(n);
  }
  ::close(fd);
  return data;
}

}  // namespace

uint64_t Checksum64(const void* data, size_t bytes, uint64_t seed) {
  // Word-wise multiply-xorshift (in the spirit of wyhash/xxhash) so checking
  // a tile costs far less than reading it; it guards against torn writes,
  // not adversaries.
  const auto* p = static_cast<const unsigned char*>(data);
  uint64_t h = seed ^ (0x9E3779B97F4A7C15ull * (bytes + 1));
  size_t i = 0;
  for (; i + 8 <= bytes; i += 8) {
    uint64_t w;
    std::memcpy(&w, p + i, 8);
    h = (h ^ w) * 0xBF58476D1CE4E5B9ull;
    h ^= h >> 31;
  }
  uint64_t tail = 0;
  std::memcpy(&tail, p + i, bytes - i);
  h = (h ^ tail) * 0x94D049BB133111EBull;
  return h ^ (h >> 29);
}

uint64_t PackTileKey(const TileKey& k) {
  // 21 bits per axis (offset binary) covers +-1M tiles per axis.
  auto enc = [](int32_t v) {
    return static_cast<uint64_t>(static_cast<int64_t>(v) + (1 << 20)) & 0x1FFFFF;
  };
  return (enc(k.x) << 42) | (enc(k.y) << 21) | enc(k.z);
}

std::string TileFileName(uint32_t id) { return "tiles/" + std::to_string(id) + ".tile"; }

int64_t TileData::Find(uint32_t s) const {
  auto it = std::lower_bound(source_index.begin(), source_index.end(), s);
  if (it == source_index.end() || *it != s) return -1;
  return it - source_index.begin();
}

void WriteTileFile(const std::string& path, const TileData& tile) {
  const size_t n = tile.size();
  LIMNER_CHECK(
      tile.source_index.size() == n && (tile.intensity.empty() || tile.intensity.size() == n),
      "tile " << tile.id << ": attribute arrays disagree in size");
  TileHeader h{};
  std::memcpy(h.magic, kTileMagic, 8);
  h.version = kTileStoreSchemaVersion;
  h.flags = tile.intensity.empty() ? 0 : kTileFlagIntensity;
  h.count = n;
  for (int a = 0; a < 3; ++a) h.origin[a] = tile.origin[a];
  h.id = tile.id;
  // The checksum chains over the pieces, so the arrays are written straight
  // from the tile without first being copied into one buffer.
  struct Piece {
    const void* data;
    size_t bytes;
  };
  const Piece pieces[3] = {{tile.positions.data(), n * sizeof(Eigen::Vector3f)},
                           {tile.intensity.data(), tile.intensity.size() * sizeof(float)},
                           {tile.source_index.data(), n * sizeof(uint32_t)}};
  uint64_t sum = Checksum64(&h, sizeof(h));
  for (const Piece& piece : pieces) sum = Checksum64(piece.data, piece.bytes, sum);

  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  LIMNER_CHECK(fd >= 0, path << ": cannot create: " << std::strerror(errno));
  auto put = [&](const void* data, size_t bytes) {
    const char* p = static_cast<const char*>(data);
    while (bytes > 0) {
      const ssize_t w = ::write(fd, p, bytes);
      if (w <= 0) {
        const int e = errno;
        ::close(fd);
        LIMNER_THROW(path << ": write failed: " << std::strerror(e));
      }
      p += w;
      bytes -= static_cast<size_t>(w);
    }
  };
  put(&h, sizeof(h));
  for (const Piece& piece : pieces) put(piece.data, piece.bytes);
  put(&sum, sizeof(sum));
  LIMNER_CHECK(::close(fd) == 0, path << ": close failed: " << std::strerror(errno));
}

TileData ReadTileFile(const std::string& path) {
  const std::string buf = ReadWholeFile(path);
  LIMNER_CHECK(buf.size() >= sizeof(TileHeader) + 8, path << ": truncated tile file");
  TileHeader h;
  std::memcpy(&h, buf.data(), sizeof(h));
  LIMNER_CHECK(std::memcmp(h.magic, kTileMagic, 8) == 0, path << ": not a tile file");
  LIMNER_CHECK(h.version == static_cast<uint32_t>(kTileStoreSchemaVersion),
               path << ": tile format version " << h.version << " unsupported");
  const bool with_i = (h.flags & kTileFlagIntensity) != 0;
  const size_t n = h.count;
  const size_t expect = sizeof(h) + n * 12 + (with_i ? n * 4 : 0) + n * 4 + 8;
  LIMNER_CHECK(buf.size() == expect, path << ": size " << buf.size() << " does not match its " << n
                                          << " points (" << expect << " bytes expected)");
  uint64_t sum;
  std::memcpy(&sum, buf.data() + buf.size() - 8, 8);
  uint64_t check = Checksum64(buf.data(), sizeof(h));
  const char* q = buf.data() + sizeof(h);
  for (const size_t bytes : {n * 12, with_i ? n * 4 : 0, n * 4}) {
    check = Checksum64(q, bytes, check);
    q += bytes;
  }
  LIMNER_CHECK(sum == check, path << ": checksum mismatch");
  TileData t;
  t.id = h.id;
  t.origin = Eigen::Vector3d(h.origin[0], h.origin[1], h.origin[2]);
  const char* p = buf.data() + sizeof(h);
  t.positions.resize(n);
  std::memcpy(static_cast<void*>(t.positions.data()), p, n * 12);
  p += n * 12;
  if (with_i) {
    t.intensity.resize(n);
    std::memcpy(t.intensity.data(), p, n * 4);
    p += n * 4;
  }
  t.source_index.resize(n);
  std::memcpy(t.source_index.data(), p, n * 4);
  return t;
}

StoreStatus InspectStore(const std::string& dir) {
  StoreStatus s;
  struct stat st {};
  if (::stat(CatalogPath(dir).c_str(), &st) != 0) {
    s.state = "empty";
    return s;
  }
  s.exists = true;
  auto db = OpenTileCatalog(dir);
  s.state = GetMeta(*db, "state");
  if (s.state.empty()) s.state = "empty";
  s.source = GetMeta(*db, "source");
  s.complete = s.state == "complete";
  const std::string points = GetMeta(*db, "points");
  if (!points.empty()) s.points = std::stoull(points);
  return s;
}

TileStore::TileStore(const std::string& dir) : dir_(dir) {
  const StoreStatus status = InspectStore(dir);
  LIMNER_CHECK(status.complete, dir << ": no completely ingested map here (state: " << status.state
                                    << "); run `limner ingest` first");
  auto db = OpenTileCatalog(dir);
  tile_size_ = std::stod(GetMeta(*db, "tile_size"));
  point_count_ = std::stoull(GetMeta(*db, "points"));
  has_intensity_ = GetMeta(*db, "has_intensity") == "1";
  {
    Statement s(*db,
                "SELECT id, kx, ky, kz, ox, oy, oz, min_x, min_y, min_z, max_x, max_y, max_z,"
                " point_count, file FROM tiles ORDER BY id");
    while (s.Step()) {
      TileInfo t;
      t.id = static_cast<uint32_t>(s.ColumnInt(0));
      t.key = {static_cast<int32_t>(s.ColumnInt(1)), static_cast<int32_t>(s.ColumnInt(2)),
               static_cast<int32_t>(s.ColumnInt(3))};
      t.origin = {s.ColumnDouble(4), s.ColumnDouble(5), s.ColumnDouble(6)};
      t.bounds = Eigen::AlignedBox3d(
          Eigen::Vector3d(s.ColumnDouble(7), s.ColumnDouble(8), s.ColumnDouble(9)),
          Eigen::Vector3d(s.ColumnDouble(10), s.ColumnDouble(11), s.ColumnDouble(12)));
      t.point_count = static_cast<uint64_t>(s.ColumnInt(13));
      t.file = s.ColumnText(14);
      LIMNER_CHECK(t.id == tiles_.size(), dir << ": tile ids are not dense at " << t.id);
      tiles_.push_back(t);
    }
    s.Reset();
  }
  for (const TileInfo& t : tiles_) key_index_.emplace_back(PackTileKey(t.key), t.id);
  std::sort(key_index_.begin(), key_index_.end());

  const std::string map_path = StoreLayout(dir).point_tiles();
  const int fd = ::open(map_path.c_str(), O_RDONLY | O_CLOEXEC);
  LIMNER_CHECK(fd >= 0, map_path << ": cannot open: " << std::strerror(errno));
  struct stat st {};
  ::fstat(fd, &st);
  point_tiles_bytes_ = static_cast<size_t>(st.st_size);
  if (point_tiles_bytes_ != point_count_ * 4) {
    ::close(fd);
    LIMNER_THROW(map_path << ": " << point_tiles_bytes_ << " bytes for " << point_count_
                          << " points");
  }
  if (point_tiles_bytes_ > 0) {
    void* m = ::mmap(nullptr, point_tiles_bytes_, PROT_READ, MAP_SHARED, fd, 0);
    ::close(fd);
    LIMNER_CHECK(m != MAP_FAILED, map_path << ": mmap failed");
    point_tiles_ = static_cast<const uint32_t*>(m);
  } else {
    ::close(fd);
  }
}

TileStore::~TileStore() {
  if (point_tiles_) ::munmap(const_cast<uint32_t*>(point_tiles_), point_tiles_bytes_);
}

Eigen::AlignedBox3d TileStore::bounds() const {
  Eigen::AlignedBox3d box;
  for (const TileInfo& t : tiles_) box.extend(t.bounds);
  return box;
}

const TileInfo& TileStore::tile(uint32_t id) const {
  LIMNER_CHECK(id < tiles_.size(),
               "tile " << id << " out of range (" << tiles_.size() << " tiles)");
  return tiles_[id];
}

const TileInfo* TileStore::FindTile(const TileKey& key) const {
  const uint64_t k = PackTileKey(key);
  auto it = std::lower_bound(key_index_.begin(), key_index_.end(), std::make_pair(k, uint32_t{0}));
  if (it == key_index_.end() || it->first != k) return nullptr;
  return &tiles_[it->second];
}

TileKey TileStore::KeyOf(const Eigen::Vector3d& p) const {
  return {static_cast<int32_t>(std::floor(p.x() / tile_size_)),
          static_cast<int32_t>(std::floor(p.y() / tile_size_)),
          static_cast<int32_t>(std::floor(p.z() / tile_size_))};
}

TileData TileStore::ReadTile(uint32_t id) const {
  const TileInfo& info = tile(id);
  TileData t = ReadTileFile(layout().tile_file(info.file));
  LIMNER_CHECK(t.id == id && t.size() == info.point_count,
               layout().tile_file(info.file)
                   << ": tile " << t.id << " with " << t.size() << " points, the catalog says tile "
                   << id << " with " << info.point_count);
  return t;
}

uint32_t TileStore::TileOf(uint32_t source_index) const {
  LIMNER_CHECK(source_index < point_count_,
               "source_index " << source_index << " out of range (" << point_count_ << " points)");
  return point_tiles_[source_index];
}

void TileStore::TilesOf(const std::vector<uint32_t>& source_indices,
                        std::vector<uint32_t>* tiles) const {
  const size_t n = source_indices.size();
  tiles->resize(n);
  if (n == 0) return;
  std::vector<uint32_t> order(n);
  for (uint32_t k = 0; k < n; ++k) order[k] = k;
  std::sort(order.begin(), order.end(),
            [&](uint32_t a, uint32_t b) { return source_indices[a] < source_indices[b]; });
  const std::string path = layout().point_tiles();
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  LIMNER_CHECK(fd >= 0, path << ": cannot open: " << std::strerror(errno));
  constexpr size_t kWindow = 16384;  // entries per read: 64 KB
  std::vector<uint32_t> window(kWindow);
  uint64_t first = 0, count = 0;  // the window holds [first, first + count)
  for (uint32_t k : order) {
    const uint32_t s = source_indices[k];
    if (s >= point_count_) {
      ::close(fd);
      LIMNER_THROW("source_index " << s << " out of range (" << point_count_ << " points)");
    }
    if (s < first || s >= first + count) {
      first = s;
      count = std::min<uint64_t>(kWindow, point_count_ - s);
      const ssize_t want = static_cast<ssize_t>(count * 4);
      if (::pread(fd, window.data(), count * 4, static_cast<off_t>(first * 4)) != want) {
        ::close(fd);
        LIMNER_THROW(path << ": short read at entry " << first);
      }
    }
    (*tiles)[k] = window[s - first];
  }
  ::close(fd);
}

PointLocation TileStore::Locate(uint32_t source_index) const {
  PointLocation loc;
  loc.tile = TileOf(source_index);
  const TileData t = ReadTile(loc.tile);
  const int64_t i = t.Find(source_index);
  LIMNER_CHECK(i >= 0, "source_index " << source_index << " missing from tile " << loc.tile);
  loc.index = static_cast<uint32_t>(i);
  return loc;
}

}  // namespace limner::storage
