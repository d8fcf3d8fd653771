// Nearest-point lookup over a map (PCL kd-tree, kept out of this header).
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <memory>
#include <vector>

namespace limner {

class NearestIndex {
 public:
  // Positions are copied relative to their first point, so float precision
  // holds at UTM-sized coordinates.
  explicit NearestIndex(const std::vector<Eigen::Vector3d>& positions);
  ~NearestIndex();
  NearestIndex(const NearestIndex&) = delete;
  NearestIndex& operator=(const NearestIndex&) = delete;
  // Index of the nearest point; size_t(-1) for an empty map.
  size_t Nearest(const Eigen::Vector3d& query) const;
  size_t MemoryBytes() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace limner
