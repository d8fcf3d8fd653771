#include "engine/nearest.h"

#include <pcl/kdtree/kdtree_flann.h>
#include <pcl/point_types.h>

namespace limner {

struct NearestIndex::Impl {
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  pcl::PointCloud<pcl::PointXYZ>::Ptr cloud{new pcl::PointCloud<pcl::PointXYZ>};
  pcl::KdTreeFLANN<pcl::PointXYZ> tree;
};

NearestIndex::NearestIndex(const std::vector<Eigen::Vector3d>& positions)
    : impl_(std::make_unique<Impl>()) {
  if (positions.empty()) return;
  impl_->origin = positions.front();
  impl_->cloud->resize(positions.size());
  for (size_t i = 0; i < positions.size(); ++i) {
    const Eigen::Vector3f p = (positions[i] - impl_->origin).cast<float>();
    (*impl_->cloud)[i] = pcl::PointXYZ(p.x(), p.y(), p.z());
  }
  impl_->tree.setSortedResults(true);
  impl_->tree.setInputCloud(impl_->cloud);
}

NearestIndex::~NearestIndex() = default;

size_t NearestIndex::Nearest(const Eigen::Vector3d& query) const {
  if (impl_->cloud->empty()) return static_cast<size_t>(-1);
  const Eigen::Vector3f q = (query - impl_->origin).cast<float>();
  std::vector<int> index(1);
  std::vector<float> dist(1);
  if (impl_->tree.nearestKSearch(pcl::PointXYZ(q.x(), q.y(), q.z()), 1, index, dist) < 1)
    return static_cast<size_t>(-1);
  return static_cast<size_t>(index[0]);
}

size_t NearestIndex::MemoryBytes() const { return impl_->cloud->size() * 40; }

}  // namespace limner
