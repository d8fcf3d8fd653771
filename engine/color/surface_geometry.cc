#include "engine/color/surface_geometry.h"

#include <pcl/kdtree/kdtree_flann.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <atomic>
#include <thread>

#include "engine/core/check.h"
#include "engine/core/parallel.h"

namespace limner {

void NormalOptions::Validate() const {
  LIMNER_CHECK(neighbors >= 3 && neighbors <= 200,
               "normal neighbors must be in [3, 200], got " << neighbors);
  LIMNER_CHECK(threads >= 0, "threads must be >= 0, got " << threads);
}

void EstimateNormalsInPlace(SurfaceGeometry* g, const NormalOptions& options) {
  EstimateNormalsInPlace(g, options, g->positions.size());
}

void EstimateNormalsInPlace(SurfaceGeometry* g, const NormalOptions& options, size_t fit_count) {
  options.Validate();
  const size_t n = g->positions.size();
  LIMNER_CHECK(fit_count <= n, "fit_count " << fit_count << " exceeds the " << n << " points");
  g->normals.assign(fit_count, Eigen::Vector3f::Zero());
  g->spacing.assign(fit_count, 0.0f);
  if (n < 3) return;

  pcl::PointCloud<pcl::PointXYZ>::Ptr cloud(new pcl::PointCloud<pcl::PointXYZ>);
  cloud->resize(n);
  for (size_t i = 0; i < n; ++i) {
    (*cloud)[i].x = g->positions[i].x();
    (*cloud)[i].y = g->positions[i].y();
    (*cloud)[i].z = g->positions[i].z();
  }
  pcl::KdTreeFLANN<pcl::PointXYZ> tree(false);  // unsorted results: faster
  tree.setInputCloud(cloud);
  const int k = std::min<int>(options.neighbors, static_cast<int>(n));

  ParallelFor(fit_count, options.threads, [&](size_t begin, size_t end) {
    std::vector<int> idx(k);
    std::vector<float> d2(k);
    for (size_t i = begin; i < end; ++i) {
      const int found = tree.nearestKSearch((*cloud)[i], k, idx, d2);
      if (found < 3) continue;
      FitPlane(g->positions, idx.data(), d2.data(), found, &g->normals[i], &g->spacing[i]);
    }
  });
}

SurfaceGeometry EstimateSurfaceGeometry(const PointCloud& cloud, const NormalOptions& options) {
  SurfaceGeometry g;
  const size_t n = cloud.size();
  if (n > 0) {
    Eigen::Vector3d lo = cloud.positions[0], hi = cloud.positions[0];
    for (const auto& p : cloud.positions) {
      lo = lo.cwiseMin(p);
      hi = hi.cwiseMax(p);
    }
    g.origin = (0.5 * (lo + hi)).array().round().matrix();
  }
  g.positions.resize(n);
  for (size_t i = 0; i < n; ++i) g.positions[i] = (cloud.positions[i] - g.origin).cast<float>();
  EstimateNormalsInPlace(&g, options);
  return g;
}

void FitPlane(const std::vector<Eigen::Vector3f>& positions, const int* idx, const float* d2,
              int found, Eigen::Vector3f* normal, float* spacing) {
  Eigen::Vector3f mean = Eigen::Vector3f::Zero();
  double dist_sum = 0;
  int dist_count = 0;
  for (int j = 0; j < found; ++j) {
    mean += positions[idx[j]];
    if (d2[j] > 0) {
      dist_sum += std::sqrt(d2[j]);
      ++dist_count;
    }
  }
  mean /= static_cast<float>(found);
  Eigen::Matrix3f cov = Eigen::Matrix3f::Zero();
  for (int j = 0; j < found; ++j) {
    const Eigen::Vector3f d = positions[idx[j]] - mean;
    cov += d * d.transpose();
  }
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3f> es;
  es.computeDirect(cov);
  *normal = es.eigenvectors().col(0).normalized();
  *spacing = dist_count > 0 ? static_cast<float>(dist_sum / dist_count) : 0.0f;
}

}  // namespace limner
