#include "storage/tile_normals.h"

#include <fcntl.h>
#include <unistd.h>

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <mutex>
#include <sstream>
#include <tuple>
#include <unordered_map>

#include "engine/core/check.h"
#include "engine/core/parallel.h"
#include "engine/io/atomic_file.h"
#include "storage/store_layout.h"
#include "storage/tile_cache.h"
#include "storage/tile_store.h"

namespace limner::storage {
namespace fs = std::filesystem;
namespace {

std::string NormalsPath(const TileStore& store, uint32_t id) { return store.layout().normals(id); }
std::string ParamsPath(const TileStore& store) { return store.layout().normals_params(); }
std::string CompletePath(const TileStore& store) { return store.layout().normals_complete(); }

std::string ParamsText(const TileNormalOptions& o) {
  std::ostringstream s;
  s.precision(17);
  s << "neighbors " << o.normals.neighbors << "\nhalo_m " << o.halo_m << "\n";
  return s.str();
}

std::string ReadAll(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return "";
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

// Size and checksum of a normals file for a tile of n points.
bool ValidNormals(const std::string& buf, size_t n) {
  if (buf.size() != 8 + n * 16 + 8) return false;
  uint64_t count = 0, sum = 0;
  std::memcpy(&count, buf.data(), 8);
  std::memcpy(&sum, buf.data() + buf.size() - 8, 8);
  return count == n && sum == Checksum64(buf.data(), buf.size() - 8);
}

// Exact k nearest neighbours on a uniform grid of cells: the query visits
// rings of cells around its own until the k-th distance found is within the
// ring's reach. Measured on the default synthetic map (1.2 M points, 38
// tiles, 0.93 M halo points, 2 threads): the halo copy takes 0.2
// thread-seconds, the k-NN queries and fits 16 with PCL's kd-tree (FLANN)
// and 11.6 with this grid; the same neighbours (ties aside), so the same
// normals as the in-memory path within float rounding (tested).
class GridKnn {
 public:
  GridKnn(const std::vector<Eigen::Vector3f>& points, float cell) : points_(points), cell_(cell) {
    inv_cell_ = 1.0f / cell;
    std::vector<std::pair<uint64_t, uint32_t>> keyed(points.size());
    for (uint32_t i = 0; i < points.size(); ++i) keyed[i] = {Key(CellOf(points[i])), i};
    std::sort(keyed.begin(), keyed.end());
    order_.resize(points.size());
    for (size_t i = 0; i < keyed.size(); ++i) order_[i] = keyed[i].second;
    cells_.reserve(keyed.size() / 4 + 16);
    for (size_t b = 0; b < keyed.size();) {
      size_t e = b;
      while (e < keyed.size() && keyed[e].first == keyed[b].first) ++e;
      cells_.emplace(keyed[b].first, std::make_pair(uint32_t(b), uint32_t(e)));
      b = e;
    }
  }

  // Up to k neighbours of point q (itself included, as PCL includes it).
  int Search(const Eigen::Vector3f& q, int k, std::vector<int>* idx, std::vector<float>* d2) {
    heap_.clear();
    const Eigen::Vector3i c = CellOf(q);
    auto offer = [&](uint32_t p) {
      const float dd = (points_[p] - q).squaredNorm();
      if (static_cast<int>(heap_.size()) < k) {
        heap_.push_back({dd, p});
        std::push_heap(heap_.begin(), heap_.end());
      } else if (dd < heap_.front().first) {
        std::pop_heap(heap_.begin(), heap_.end());
        heap_.back() = {dd, p};
        std::push_heap(heap_.begin(), heap_.end());
      }
    };
    constexpr int kMaxRing = 6;
    bool certified = false;
    for (int r = 0; r <= kMaxRing && !certified; ++r) {
      for (int dx = -r; dx <= r; ++dx)
        for (int dy = -r; dy <= r; ++dy)
          for (int dz = -r; dz <= r; ++dz) {
            if (std::max({std::abs(dx), std::abs(dy), std::abs(dz)}) != r) continue;  // shell
            auto it = cells_.find(Key({c.x() + dx, c.y() + dy, c.z() + dz}));
            if (it == cells_.end()) continue;
            for (uint32_t j = it->second.first; j < it->second.second; ++j) offer(order_[j]);
          }
      // Every point not visited yet is farther than r cells from q.
      const float reach = r * cell_;
      certified = static_cast<int>(heap_.size()) == k && heap_.front().first <= reach * reach;
    }
    if (!certified) {  // an isolated point: scan everything (rare, exact)
      heap_.clear();
      for (uint32_t p = 0; p < points_.size(); ++p) offer(p);
    }
    const int found = static_cast<int>(heap_.size());
    for (int i = 0; i < found; ++i) {
      (*idx)[i] = static_cast<int>(heap_[i].second);
      (*d2)[i] = heap_[i].first;
    }
    return found;
  }

 private:
  Eigen::Vector3i CellOf(const Eigen::Vector3f& p) const {
    return {static_cast<int>(std::floor(p.x() * inv_cell_)),
            static_cast<int>(std::floor(p.y() * inv_cell_)),
            static_cast<int>(std::floor(p.z() * inv_cell_))};
  }
  static uint64_t Key(const Eigen::Vector3i& c) {
    return (uint64_t(uint32_t(c.x()) & 0x1fffff) << 42) |
           (uint64_t(uint32_t(c.y()) & 0x1fffff) << 21) | (uint64_t(uint32_t(c.z()) & 0x1fffff));
  }
  const std::vector<Eigen::Vector3f>& points_;
  float cell_, inv_cell_;
  std::vector<uint32_t> order_;
  std::unordered_map<uint64_t, std::pair<uint32_t, uint32_t>> cells_;
  std::vector<std::pair<float, uint32_t>> heap_;
};

// EstimateNormalsInPlace's plane fit (mean, covariance, smallest
// eigenvector; spacing = mean distance to the neighbours) for the first
// `own` points, on grid neighbours.
void FitWithGrid(SurfaceGeometry* g, size_t own, int neighbors) {
  const size_t n = g->positions.size();
  g->normals.assign(own, Eigen::Vector3f::Zero());
  g->spacing.assign(own, 0.0f);
  if (n < 3) return;
  // A cell of about the local spacing x 2 keeps the first rings small.
  Eigen::AlignedBox3f box;
  for (const auto& p : g->positions) box.extend(p);
  const Eigen::Vector3f ext = box.sizes().cwiseMax(1e-3f);
  const float area = ext.x() * ext.y() + ext.y() * ext.z() + ext.x() * ext.z();
  const float cell = std::max(1e-3f, std::sqrt(area / std::max<size_t>(1, n)) * 3.0f);
  GridKnn grid(g->positions, cell);
  const int k = std::min<int>(neighbors, static_cast<int>(n));
  std::vector<int> idx(k);
  std::vector<float> d2(k);
  for (size_t i = 0; i < own; ++i) {
    const int found = grid.Search(g->positions[i], k, &idx, &d2);
    if (found < 3) continue;
    FitPlane(g->positions, idx.data(), d2.data(), found, &g->normals[i], &g->spacing[i]);
  }
}

}  // namespace

void TileNormalOptions::Validate() const {
  normals.Validate();
  LIMNER_CHECK(halo_m >= 0 && std::isfinite(halo_m), "halo_m must be >= 0, got " << halo_m);
}

bool TileNormalsComplete(const TileStore& store, const TileNormalOptions& options) {
  return ReadAll(CompletePath(store)) == ParamsText(options);
}

TileNormalResult EstimateTileNormals(const TileStore& store, TileCache* cache,
                                     const TileNormalOptions& options) {
  options.Validate();
  const auto t0 = std::chrono::steady_clock::now();
  TileNormalResult r;
  const std::string params = ParamsText(options);
  if (ReadAll(ParamsPath(store)) != params) {
    // Normals of other options (or of an unknown run) are not resumed.
    std::error_code ec;
    fs::remove_all(store.layout().normals_dir(), ec);
    LIMNER_CHECK(!ec, store.dir() << "/normals: cannot remove: " << ec.message());
    fs::create_directories(store.layout().normals_dir());
    WriteFileAtomically(ParamsPath(store), params);
  }
  std::error_code ec;
  fs::remove(CompletePath(store), ec);
  // Key order keeps a tile's neighbours recently used, so the cache hits.
  std::vector<const TileInfo*> order;
  for (const TileInfo& t : store.tiles()) order.push_back(&t);
  std::sort(order.begin(), order.end(), [](const TileInfo* a, const TileInfo* b) {
    return std::tie(a->key.x, a->key.y, a->key.z) < std::tie(b->key.x, b->key.y, b->key.z);
  });
  std::atomic<size_t> tiles{0};
  std::atomic<uint64_t> points{0}, halo_points{0};
  std::mutex time_mutex;
  ParallelFor(
      order.size(), options.normals.threads,
      [&](size_t b, size_t e) {
        // Each tile on one thread: the tiles are the parallelism.
        NormalOptions fit = options.normals;
        fit.threads = 1;
        SurfaceGeometry g;
        double gather_s = 0, fit_s = 0, write_s = 0;
        auto lap = [t = std::chrono::steady_clock::now()]() mutable {
          const auto now = std::chrono::steady_clock::now();
          const double s = std::chrono::duration<double>(now - t).count();
          t = now;
          return s;
        };
        for (size_t k = b; k < e; ++k) {
          const TileInfo* info = order[k];
          const std::string path = NormalsPath(store, info->id);
          if (ValidNormals(ReadAll(path), info->point_count)) continue;  // resumed
          lap();
          const auto tile = cache->Get(info->id);
          std::vector<Eigen::Vector3f>& positions = g.positions;
          positions.assign(tile->positions.begin(), tile->positions.end());
          const size_t own = positions.size();
          Eigen::AlignedBox3d halo = info->bounds;
          halo.min().array() -= options.halo_m;
          halo.max().array() += options.halo_m;
          for (int dx = -1; dx <= 1; ++dx)
            for (int dy = -1; dy <= 1; ++dy)
              for (int dz = -1; dz <= 1; ++dz) {
                if (dx == 0 && dy == 0 && dz == 0) continue;
                const TileInfo* nb =
                    store.FindTile({info->key.x + dx, info->key.y + dy, info->key.z + dz});
                if (!nb || !nb->bounds.intersects(halo)) continue;
                const auto other = cache->Get(nb->id);
                // The halo box in the neighbour's float frame: one compare
                // per point instead of a conversion to world coordinates.
                const Eigen::Vector3f lo = (halo.min() - other->origin).cast<float>();
                const Eigen::Vector3f hi = (halo.max() - other->origin).cast<float>();
                const Eigen::Vector3f shift = (other->origin - tile->origin).cast<float>();
                for (const Eigen::Vector3f& p : other->positions)
                  if ((p.array() >= lo.array()).all() && (p.array() <= hi.array()).all())
                    positions.push_back(p + shift);
              }
          halo_points += positions.size() - own;
          gather_s += lap();
          FitWithGrid(&g, own, fit.neighbors);
          fit_s += lap();
          std::string buf;
          const uint64_t n = own;
          buf.append(reinterpret_cast<const char*>(&n), 8);
          buf.append(reinterpret_cast<const char*>(g.normals.data()),
                     own * sizeof(Eigen::Vector3f));
          buf.append(reinterpret_cast<const char*>(g.spacing.data()), own * sizeof(float));
          const uint64_t sum = Checksum64(buf.data(), buf.size());
          buf.append(reinterpret_cast<const char*>(&sum), 8);
          WriteFileRenamed(path, buf);
          write_s += lap();
          ++tiles;
          points += own;
        }
        std::lock_guard<std::mutex> lock(time_mutex);
        r.gather_seconds += gather_s;
        r.fit_seconds += fit_s;
        r.write_seconds += write_s;
      },
      1);
  // One sync makes every tile's file durable before the stage says complete.
  const int dfd = ::open(store.layout().normals_dir().c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    ::syncfs(dfd);
    ::close(dfd);
  }
  WriteFileAtomically(CompletePath(store), params);
  r.tiles = tiles;
  r.points = points;
  r.halo_points = halo_points;
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return r;
}

void ReadTileGeometry(const TileStore& store, TileCache* cache, uint32_t id, SurfaceGeometry* g,
                      std::string* buffer) {
  const auto tile = cache->Get(id);
  g->origin = tile->origin;
  g->positions.assign(tile->positions.begin(), tile->positions.end());
  const std::string path = NormalsPath(store, id);
  std::string& buf = *buffer;
  {
    std::ifstream in(path, std::ios::binary | std::ios::ate);
    LIMNER_CHECK(in, path << ": missing; run the normals stage (limner ingest --normals)");
    const std::streamoff size = in.tellg();
    LIMNER_CHECK(size >= 0, path << ": cannot read its size");
    buf.resize(static_cast<size_t>(size));
    in.seekg(0);
    in.read(buf.data(), size);
    LIMNER_CHECK(in.gcount() == size, path << ": short read");
  }
  const size_t n = tile->size();
  LIMNER_CHECK(buf.size() == 8 + n * 16 + 8, path << ": size does not match tile " << id);
  uint64_t sum;
  std::memcpy(&sum, buf.data() + buf.size() - 8, 8);
  LIMNER_CHECK(sum == Checksum64(buf.data(), buf.size() - 8), path << ": checksum mismatch");
  g->normals.resize(n);
  g->spacing.resize(n);
  std::memcpy(static_cast<void*>(g->normals.data()), buf.data() + 8, n * 12);
  std::memcpy(g->spacing.data(), buf.data() + 8 + n * 12, n * 4);
}

SurfaceGeometry ReadTileGeometry(const TileStore& store, TileCache* cache, uint32_t id) {
  SurfaceGeometry g;
  std::string buffer;
  ReadTileGeometry(store, cache, id, &g, &buffer);
  return g;
}

}  // namespace limner::storage
