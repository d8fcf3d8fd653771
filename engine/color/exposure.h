// Exposure compensation: images of one session differ in gain (auto
// exposure). Shared points give log(color) = log(gain_i) + log(albedo_p);
// the median log-ratio per image pair, fitted by weighted least squares with
// the mean log-gain of each connected component (of its images within a
// factor 1.5 of its median) fixed at 0, brings every image to a common
// exposure before merging.
//
// Memory is bounded: the views are fed one point at a time (ExposurePairs),
// so the store path can group them per tile, and each image pair keeps at
// most max_pair_samples log-ratios, chosen by a hash of the point id (the
// same ones whatever the feeding order); the pair's weight and the
// min_shared_points test still count all of its shared points.
#pragma once

#include <cstddef>
#include <cstdint>
#include <unordered_map>
#include <vector>

#include "engine/color/candidate.h"

namespace limner {

struct ExposureOptions {
  bool enabled = true;
  int min_shared_points = 200;  // fewer shared observations: the image keeps gain 1
  // Log-ratios kept per image pair for its median (a no-op below this).
  size_t max_pair_samples = size_t{1} << 15;
  void Validate() const;
};

// Clean (no flags), unsaturated views take part.
bool UsableForExposure(const Candidate& c);

struct ExposureView {
  uint16_t image;
  float log_lum;
};
ExposureView MakeExposureView(const Candidate& c);

// The pairwise statistics, fed point by point; mergeable, so threads can
// each fill one and merge them (the result does not depend on the order).
class ExposurePairs {
 public:
  ExposurePairs(size_t num_images, const ExposureOptions& options);
  // One point's usable views, sorted by image (at least two to contribute).
  void AddPoint(uint32_t point, const ExposureView* views, size_t count);
  void Merge(ExposurePairs&& other);
  // One gain per image (divide an image's colors by it).
  std::vector<float> Solve() const;

 private:
  struct Sample {
    uint64_t hash;
    float ratio;
    bool operator<(const Sample& o) const { return hash < o.hash; }
  };
  struct Pair {
    uint64_t shared = 0;
    std::vector<Sample> samples;  // max-heap on hash, at most max_pair_samples
  };
  void AddSample(uint64_t key, Sample s, uint64_t shared);
  size_t num_images_;
  ExposureOptions options_;
  std::unordered_map<uint64_t, Pair> pairs_;
};

// One gain per image (divide an image's colors by it).
std::vector<float> EstimateExposureGains(size_t num_points,
                                         const std::vector<CandidateList>& candidates,
                                         const ExposureOptions& options);

}  // namespace limner
