// A spinning 32-beam LiDAR on the servo (VLP-32-like: elevations -16..+15 deg,
// 1800 firings per revolution = 0.2 deg, 10 Hz), fired in time order along the
// rig path. The map keeps one beam out of every window of `stride` beams (as
// FAST-LIO's point_filter_num does), so any point count can be reached along
// the whole path. Every random quantity is keyed by the global beam index,
// so any range of kept beams can be simulated independently, in any order.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "engine/core/point_cloud.h"
#include "engine/synth/rig_path.h"
#include "engine/synth/synth_scene.h"

namespace limner::synth {

struct LidarSpec {
  int beams = 32;
  double elevation_min_deg = -16.0;
  double elevation_max_deg = 15.0;
  int firings_per_revolution = 1800;
  double revolutions_per_s = 10.0;
  double max_range_m = 80.0;
  double min_range_m = 0.5;
  double drop_probability = 0.02;
};

struct LidarPoints {
  std::vector<Eigen::Vector3d> positions;  // world frame, rounded to float
  std::vector<float> intensity;            // 0-255
  std::vector<double> timestamp;           // seconds since the start of the path
  std::vector<Rgb> true_rgb;               // albedo at the true (noise-free) hit
  void clear() {
    positions.clear();
    intensity.clear();
    timestamp.clear();
    true_rgb.clear();
  }
  size_t size() const { return positions.size(); }
};

class LidarSimulator {
 public:
  LidarSimulator(const Scene& scene, const RigPath& rig, const LidarSpec& spec,
                 double range_noise_m, uint64_t seed);

  // Beams fired over the rig's whole duration.
  uint64_t total_beams() const { return total_beams_; }
  double beams_per_second() const;

  // Keep one beam per window of `stride` (>= 1) consecutive beams.
  void set_stride(double stride);
  double stride() const { return stride_; }
  // Emit k (>= 1) samples per return: the return itself and k-1 jittered
  // over the beam's footprint on the hit surface, each shaded there (`limner
  // synth --densify K`). Ray casting dominates the simulation, so this makes
  // a K-times denser map of the same surfaces for about the cost of one.
  // Counts (CountReturns, the plan) include the extra samples; the k samples
  // of one return are consecutive. k = 1 is the plain simulation, bit for bit.
  void set_densify(int k);
  int densify() const { return densify_; }
  // Number of kept beams (returns or not): kept beam j, j in [0, kept_beams()).
  uint64_t kept_beams() const { return kept_beams_; }

  // Number of returns among kept beams [j0, j1).
  uint64_t CountReturns(uint64_t j0, uint64_t j1) const;
  // Appends the returns among kept beams [j0, j1) to *out, in time order.
  void Simulate(uint64_t j0, uint64_t j1, LidarPoints* out) const;

 private:
  // One jittered sample around the return `hit` of beam i (k-th extra).
  void AppendJittered(const Hit& hit, const Eigen::Vector3d& origin, const Eigen::Vector3d& dir,
                      double t, uint64_t i, int k, LidarPoints* out) const;
  template <bool kFull>
  uint64_t Run(uint64_t j0, uint64_t j1, LidarPoints* out) const;
  uint64_t WindowStart(uint64_t j) const;
  uint64_t BeamIndex(uint64_t j) const;

  const Scene& scene_;
  const RigPath& rig_;
  LidarSpec spec_;
  double range_noise_m_;
  uint64_t key_;
  uint64_t total_beams_ = 0;
  double stride_ = 1.0;
  int densify_ = 1;
  uint64_t kept_beams_ = 0;
  std::vector<Eigen::Vector2d> beam_cos_sin_;  // (cos, sin) of each beam's elevation
};

}  // namespace limner::synth
