#include "storage/tile_normals.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <tuple>

#include "engine/core/atomic_file.h"
#include "engine/core/check.h"
#include "storage/tile_cache.h"
#include "storage/tile_store.h"

namespace limner::storage {
namespace {

std::string NormalsPath(const TileStore& store, uint32_t id) {
  return store.dir() + "/normals/" + std::to_string(id) + ".bin";
}

}  // namespace

void TileNormalOptions::Validate() const {
  normals.Validate();
  LIMNER_CHECK(halo_m >= 0 && std::isfinite(halo_m), "halo_m must be >= 0, got " << halo_m);
}

TileNormalResult EstimateTileNormals(const TileStore& store, TileCache* cache,
                                     const TileNormalOptions& options) {
  options.Validate();
  const auto t0 = std::chrono::steady_clock::now();
  TileNormalResult r;
  std::filesystem::create_directories(store.dir() + "/normals");
  // Key order keeps a tile's neighbours recently used, so the cache hits.
  std::vector<const TileInfo*> order;
  for (const TileInfo& t : store.tiles()) order.push_back(&t);
  std::sort(order.begin(), order.end(), [](const TileInfo* a, const TileInfo* b) {
    return std::tie(a->key.x, a->key.y, a->key.z) < std::tie(b->key.x, b->key.y, b->key.z);
  });
  for (const TileInfo* info : order) {
    const auto tile = cache->Get(info->id);
    SurfaceGeometry g;
    g.origin = tile->origin;
    g.positions = tile->positions;
    const size_t own = g.positions.size();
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
          const Eigen::Vector3f shift = (other->origin - tile->origin).cast<float>();
          for (size_t i = 0; i < other->size(); ++i)
            if (halo.contains(other->World(i))) g.positions.push_back(other->positions[i] + shift);
        }
    r.halo_points += g.positions.size() - own;
    EstimateNormalsInPlace(&g, options.normals);
    std::string buf;
    const uint64_t n = own;
    buf.append(reinterpret_cast<const char*>(&n), 8);
    buf.append(reinterpret_cast<const char*>(g.normals.data()), own * sizeof(Eigen::Vector3f));
    buf.append(reinterpret_cast<const char*>(g.spacing.data()), own * sizeof(float));
    const uint64_t sum = Checksum64(buf.data(), buf.size());
    buf.append(reinterpret_cast<const char*>(&sum), 8);
    WriteFileAtomically(NormalsPath(store, info->id), buf);
    ++r.tiles;
    r.points += own;
  }
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return r;
}

SurfaceGeometry ReadTileGeometry(const TileStore& store, TileCache* cache, uint32_t id) {
  const auto tile = cache->Get(id);
  SurfaceGeometry g;
  g.origin = tile->origin;
  g.positions = tile->positions;
  const std::string path = NormalsPath(store, id);
  std::string buf;
  {
    std::ifstream in(path, std::ios::binary);
    LIMNER_CHECK(in, path << ": missing; run the normals stage (limner ingest --normals)");
    buf.assign(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  }
  const size_t n = tile->size();
  LIMNER_CHECK(buf.size() == 8 + n * 16 + 8, path << ": size does not match tile " << id);
  uint64_t sum;
  std::memcpy(&sum, buf.data() + buf.size() - 8, 8);
  LIMNER_CHECK(sum == Checksum64(buf.data(), buf.size() - 8), path << ": checksum mismatch");
  g.normals.resize(n);
  g.spacing.resize(n);
  std::memcpy(static_cast<void*>(g.normals.data()), buf.data() + 8, n * 12);
  std::memcpy(g.spacing.data(), buf.data() + 8 + n * 12, n * 4);
  return g;
}

}  // namespace limner::storage
