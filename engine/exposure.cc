#include "engine/exposure.h"

#include <algorithm>
#include <cmath>

#include "engine/core/check.h"
#include "engine/scoring.h"

namespace limner {

void ExposureOptions::Validate() const {
  LIMNER_CHECK(iterations >= 1 && iterations <= 100, "exposure iterations must be in [1, 100]");
  LIMNER_CHECK(min_shared_points >= 1, "exposure min_shared_points must be >= 1");
}

std::vector<float> EstimateExposureGains(size_t num_points,
                                         const std::vector<CandidateList>& candidates,
                                         const ExposureOptions& options) {
  options.Validate();
  const size_t num_images = candidates.size();
  std::vector<float> gains(num_images, 1.0f);
  if (!options.enabled || num_images < 2) return gains;

  // Observations of points seen (cleanly, unsaturated) by at least two images,
  // grouped per point in CSR form.
  auto usable = [](const Candidate& c) {
    if (c.flags) return false;
    const int lum = (c.rgb[0] * 2 + c.rgb[1] * 5 + c.rgb[2]) / 8;
    return lum >= 16 && lum <= 240;
  };
  std::vector<uint32_t> count(num_points + 1, 0);
  for (const auto& list : candidates)
    for (const Candidate& c : list)
      if (usable(c)) ++count[c.point + 1];
  std::vector<uint32_t> offset(num_points + 1, 0);
  for (size_t p = 0; p < num_points; ++p)
    offset[p + 1] = offset[p] + (count[p + 1] >= 2 ? count[p + 1] : 0);
  struct Obs {
    uint16_t image;
    float log_lum;
  };
  std::vector<Obs> obs(offset[num_points]);
  std::vector<uint32_t> fill(offset.begin(), offset.end() - 1);
  for (size_t i = 0; i < num_images; ++i) {
    for (const Candidate& c : candidates[i]) {
      if (!usable(c) || count[c.point + 1] < 2) continue;
      const float lum = 0.299f * c.rgb[0] + 0.587f * c.rgb[1] + 0.114f * c.rgb[2];
      obs[fill[c.point]++] = {static_cast<uint16_t>(i), std::log(lum)};
    }
  }
  if (obs.empty()) return gains;

  std::vector<float> log_gain(num_images, 0.0f);
  std::vector<bool> estimated(num_images, false);
  std::vector<std::vector<float>> residuals(num_images);
  for (int it = 0; it < options.iterations; ++it) {
    for (auto& r : residuals) r.clear();
    for (size_t p = 0; p < num_points; ++p) {
      const uint32_t b = offset[p], e = offset[p + 1];
      if (e == b) continue;
      float albedo = 0;
      for (uint32_t k = b; k < e; ++k) albedo += obs[k].log_lum - log_gain[obs[k].image];
      albedo /= static_cast<float>(e - b);
      for (uint32_t k = b; k < e; ++k) residuals[obs[k].image].push_back(obs[k].log_lum - albedo);
    }
    // Medians resist points whose views disagree for other reasons
    // (misregistration, specular spots, occlusion mistakes).
    for (size_t i = 0; i < num_images; ++i) {
      if (residuals[i].size() < static_cast<size_t>(options.min_shared_points)) continue;
      log_gain[i] = static_cast<float>(Quantile(std::move(residuals[i]), 0.5));
      estimated[i] = true;
      residuals[i] = {};
    }
    double mean = 0;
    size_t n = 0;
    for (size_t i = 0; i < num_images; ++i) {
      if (estimated[i]) mean += log_gain[i], ++n;
    }
    if (n > 0) {
      mean /= n;
      for (size_t i = 0; i < num_images; ++i)
        if (estimated[i]) log_gain[i] -= static_cast<float>(mean);
    }
  }
  for (size_t i = 0; i < num_images; ++i) gains[i] = std::exp(log_gain[i]);
  return gains;
}

}  // namespace limner
