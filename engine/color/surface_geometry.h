// Per-point surface geometry the coloring needs: positions relative to a
// local origin (float keeps UTM-sized maps precise), unit normals for the
// incidence angle and the local point spacing that sizes z-buffer splats.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "engine/core/point_cloud.h"

namespace limner {

struct SurfaceGeometry {
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  std::vector<Eigen::Vector3f> positions;  // world axes, relative to origin
  std::vector<Eigen::Vector3f> normals;    // unit; zero where undetermined
  std::vector<float> spacing;              // mean distance to the k nearest neighbours
  size_t size() const { return positions.size(); }
};

struct NormalOptions {
  int neighbors = 12;  // k nearest neighbours for the PCA plane fit
  int threads = 0;     // 0 = all cores
  void Validate() const;
};

// Builds a kd-tree (PCL) over the cloud and fits a plane per point.
SurfaceGeometry EstimateSurfaceGeometry(const PointCloud& cloud, const NormalOptions& options);

// Same, for positions already relative to `origin` (the tile store's path).
void EstimateNormalsInPlace(SurfaceGeometry* geometry, const NormalOptions& options);

// Fits only the first fit_count points; the others are neighbours only (a
// tile's halo). normals and spacing get fit_count entries.
void EstimateNormalsInPlace(SurfaceGeometry* geometry, const NormalOptions& options,
                            size_t fit_count);

// The PCA plane fit of one point from its `found` neighbours (indices into
// positions, squared distances d2): the normal is the smallest eigenvector,
// the spacing the mean non-zero neighbour distance. Shared by the kd-tree
// path and the tile store's grid k-NN so both fit exactly alike.
void FitPlane(const std::vector<Eigen::Vector3f>& positions, const int* idx, const float* d2,
              int found, Eigen::Vector3f* normal, float* spacing);

}  // namespace limner
