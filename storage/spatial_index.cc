#include "storage/spatial_index.h"

#include <fcntl.h>
#include <openvdb/openvdb.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <filesystem>
#include <mutex>

#include "engine/core/check.h"
#include "storage/store_layout.h"
#include "storage/tile_catalog.h"
#include "storage/tile_store.h"
#include "storage/vdb_init.h"

namespace limner::storage {

void EnsureOpenVdbInitialized() {
  static std::once_flag once;
  std::call_once(once, [] { openvdb::initialize(); });
}

namespace {

openvdb::Coord VoxelOf(const Eigen::Vector3d& p, double inv) {
  return openvdb::Coord(static_cast<int32_t>(std::floor(p.x() * inv)),
                        static_cast<int32_t>(std::floor(p.y() * inv)),
                        static_cast<int32_t>(std::floor(p.z() * inv)));
}

// The view volume in the camera frame as outward planes n.p + d > 0 (unit
// n) plus a range sphere, so boxes are tested as bounding spheres.
struct Frustum {
  std::array<Eigen::Vector4d, 5> planes;
  double max_range = 0;
  bool Outside(const Eigen::Vector3d& c, double r) const {
    for (const Eigen::Vector4d& pl : planes)
      if (pl.head<3>().dot(c) + pl[3] > r) return true;
    return c.norm() > max_range + r;
  }
};

Frustum MakeFrustum(const Camera& camera, const FrustumQuery& q) {
  // Bounds of the normalized image plane over the image border: with a
  // monotonic distortion the extremes lie on the border. Sampled densely
  // and padded, since the border maps to a curve between samples.
  double xmin = 1e300, xmax = -1e300, ymin = 1e300, ymax = -1e300;
  const double m = q.margin_px;
  const double u0 = -m, v0 = -m, u1 = camera.width - 1 + m, v1 = camera.height - 1 + m;
  constexpr int kSamples = 64;
  for (int k = 0; k <= kSamples; ++k) {
    const double a = double(k) / kSamples;
    const Eigen::Vector2d pts[4] = {{u0 + a * (u1 - u0), v0},
                                    {u0 + a * (u1 - u0), v1},
                                    {u0, v0 + a * (v1 - v0)},
                                    {u1, v0 + a * (v1 - v0)}};
    for (const Eigen::Vector2d& uv : pts) {
      const Eigen::Vector3d ray = camera.PixelToRay(uv);
      xmin = std::min(xmin, ray.x() / ray.z());
      xmax = std::max(xmax, ray.x() / ray.z());
      ymin = std::min(ymin, ray.y() / ray.z());
      ymax = std::max(ymax, ray.y() / ray.z());
    }
  }
  const double pad = 0.01 * std::max(xmax - xmin, ymax - ymin);
  xmin -= pad;
  xmax += pad;
  ymin -= pad;
  ymax += pad;
  Frustum f;
  auto plane = [](double a, double b, double c, double d) {
    const double n = std::sqrt(a * a + b * b + c * c);
    return Eigen::Vector4d(a / n, b / n, c / n, d / n);
  };
  f.planes[0] = plane(-1, 0, xmin, 0);
  f.planes[1] = plane(1, 0, -xmax, 0);
  f.planes[2] = plane(0, -1, ymin, 0);
  f.planes[3] = plane(0, 1, -ymax, 0);
  f.planes[4] = Eigen::Vector4d(0, 0, -1, q.min_range_m);
  f.max_range = q.max_range_m;
  return f;
}

}  // namespace

void FrustumQuery::Validate() const {
  LIMNER_CHECK(min_range_m >= 0 && std::isfinite(min_range_m), "min_range_m must be >= 0");
  LIMNER_CHECK(max_range_m > min_range_m && std::isfinite(max_range_m),
               "max_range_m must exceed min_range_m, got " << max_range_m);
  LIMNER_CHECK(margin_px >= 0, "margin_px must be >= 0");
}

struct SpatialIndex::Impl {
  const TileStore* store = nullptr;
  double voxel = 1;
  openvdb::Int32Grid::Ptr tiles;
  openvdb::MaskGrid::Ptr occupancy;
};

SpatialIndex::SpatialIndex(const TileStore& store) : impl_(std::make_unique<Impl>()) {
  EnsureOpenVdbInitialized();
  impl_->store = &store;
  const std::string path = store.layout().index();
  openvdb::io::File file(path);
  try {
    file.open(false);
    impl_->tiles = openvdb::gridPtrCast<openvdb::Int32Grid>(file.readGrid("tiles"));
    impl_->occupancy = openvdb::gridPtrCast<openvdb::MaskGrid>(file.readGrid("occupancy"));
    file.close();
  } catch (const openvdb::Exception& e) {
    LIMNER_THROW(path << ": cannot read the spatial index: " << e.what());
  }
  LIMNER_CHECK(impl_->tiles && impl_->occupancy, path << ": grids of unexpected types");
  impl_->voxel = impl_->occupancy->transform().voxelSize().x();
}

SpatialIndex::~SpatialIndex() = default;

double SpatialIndex::voxel_size() const { return impl_->voxel; }
uint64_t SpatialIndex::occupied_voxels() const { return impl_->occupancy->activeVoxelCount(); }

bool SpatialIndex::IsOccupied(const Eigen::Vector3d& p) const {
  return impl_->occupancy->tree().isValueOn(VoxelOf(p, 1.0 / impl_->voxel));
}

int32_t SpatialIndex::TileAt(const Eigen::Vector3d& p) const {
  return impl_->tiles->tree().getValue(VoxelOf(p, 1.0 / impl_->store->tile_size()));
}

FrustumResult SpatialIndex::QueryFrustum(const Camera& camera, const Rigid3d& world_from_camera,
                                         const FrustumQuery& q) const {
  q.Validate();
  const Frustum f = MakeFrustum(camera, q);
  const Rigid3d camera_from_world = world_from_camera.Inverse();
  const Eigen::Matrix3d R = camera_from_world.rotation.toRotationMatrix();
  const Eigen::Vector3d t = camera_from_world.translation;
  const double v = impl_->voxel;
  const double voxel_r = 0.5 * std::sqrt(3.0) * v;
  const double leaf_r = 8 * voxel_r;
  FrustumResult out;
  auto acc = impl_->occupancy->getConstAccessor();
  using LeafT = openvdb::MaskGrid::TreeType::LeafNodeType;
  for (const TileInfo& tile : impl_->store->tiles()) {
    const Eigen::Vector3d c = tile.bounds.center();
    const double r = 0.5 * tile.bounds.diagonal().norm() + voxel_r;
    if (f.Outside(R * c + t, r)) continue;
    ++out.tiles_tested;
    // Refine on the occupied voxels (leaf nodes of 8^3 first) inside the tile.
    const openvdb::Coord lo = VoxelOf(tile.bounds.min(), 1.0 / v);
    const openvdb::Coord hi = VoxelOf(tile.bounds.max(), 1.0 / v);
    bool hit = false;
    for (int32_t lx = lo.x() & ~7; lx <= hi.x() && !hit; lx += 8)
      for (int32_t ly = lo.y() & ~7; ly <= hi.y() && !hit; ly += 8)
        for (int32_t lz = lo.z() & ~7; lz <= hi.z() && !hit; lz += 8) {
          const LeafT* leaf = acc.probeConstLeaf(openvdb::Coord(lx, ly, lz));
          if (!leaf) continue;
          const Eigen::Vector3d lc((lx + 4) * v, (ly + 4) * v, (lz + 4) * v);
          if (f.Outside(R * lc + t, leaf_r)) continue;
          for (auto it = leaf->cbeginValueOn(); it; ++it) {
            const openvdb::Coord& vc = it.getCoord();
            // The voxel grid is shared by neighbouring tiles: only the
            // tile's own voxels count.
            if (vc.x() < lo.x() || vc.y() < lo.y() || vc.z() < lo.z() || vc.x() > hi.x() ||
                vc.y() > hi.y() || vc.z() > hi.z())
              continue;
            ++out.voxels_tested;
            const Eigen::Vector3d wc((vc.x() + 0.5) * v, (vc.y() + 0.5) * v, (vc.z() + 0.5) * v);
            if (!f.Outside(R * wc + t, voxel_r)) {
              hit = true;
              break;
            }
          }
        }
    if (hit) out.tiles.push_back(tile.id);
  }
  return out;
}

struct SpatialIndexBuilder::Impl {
  double tile_size = 1, voxel = 1;
  std::mutex mutex;
  openvdb::Int32Grid::Ptr tiles;
  openvdb::MaskGrid::Ptr occupancy;
};

SpatialIndexBuilder::SpatialIndexBuilder(double tile_size, double voxel)
    : impl_(std::make_unique<Impl>()) {
  EnsureOpenVdbInitialized();
  impl_->tile_size = tile_size;
  impl_->voxel = voxel;
  impl_->tiles = openvdb::Int32Grid::create(-1);
  impl_->tiles->setName("tiles");
  impl_->tiles->setTransform(openvdb::math::Transform::createLinearTransform(tile_size));
  impl_->occupancy = openvdb::MaskGrid::create();
  impl_->occupancy->setName("occupancy");
  impl_->occupancy->setTransform(openvdb::math::Transform::createLinearTransform(voxel));
}

SpatialIndexBuilder::~SpatialIndexBuilder() = default;

void SpatialIndexBuilder::AddTile(const TileInfo& info, const TileData& tile) {
  openvdb::MaskGrid::Ptr local = openvdb::MaskGrid::create();
  {
    auto acc = local->getAccessor();
    const double inv = 1.0 / impl_->voxel;
    for (size_t i = 0; i < tile.size(); ++i) acc.setValueOn(VoxelOf(tile.World(i), inv));
  }
  std::lock_guard<std::mutex> lock(impl_->mutex);
  impl_->occupancy->tree().topologyUnion(local->tree());
  impl_->tiles->tree().setValue(openvdb::Coord(info.key.x, info.key.y, info.key.z),
                                static_cast<int32_t>(info.id));
}

void SpatialIndexBuilder::Write(const std::string& path) {
  const std::string tmp = path + ".tmp";
  try {
    openvdb::io::File file(tmp);
    openvdb::GridPtrVec grids{impl_->tiles, impl_->occupancy};
    file.write(grids);
    file.close();
  } catch (const openvdb::Exception& e) {
    LIMNER_THROW(tmp << ": cannot write the spatial index: " << e.what());
  }
  const int fd = ::open(tmp.c_str(), O_RDONLY | O_CLOEXEC);
  LIMNER_CHECK(fd >= 0 && ::fsync(fd) == 0, tmp << ": fsync failed");
  ::close(fd);
  std::filesystem::rename(tmp, path);
}

}  // namespace limner::storage
