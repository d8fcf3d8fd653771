// Exposure compensation: images of one session differ in gain (auto
// exposure). Shared points give log(color) = log(gain_i) + log(albedo_p);
// alternating robust estimates of both, with the geometric mean of the gains
// fixed at 1, bring every image to a common exposure before merging.
#pragma once

#include <cstddef>
#include <vector>

#include "engine/candidate.h"

namespace limner {

struct ExposureOptions {
  bool enabled = true;
  int min_shared_points = 200;  // fewer shared observations: the image keeps gain 1
  void Validate() const;
};

// One gain per image (divide an image's colors by it).
std::vector<float> EstimateExposureGains(size_t num_points,
                                         const std::vector<CandidateList>& candidates,
                                         const ExposureOptions& options);

}  // namespace limner
