#include "engine/exposure.h"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <unordered_map>

#include "engine/core/check.h"
#include "engine/scoring.h"

namespace limner {

void ExposureOptions::Validate() const {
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

  // Every pair of views of one point gives a log-ratio of the two gains;
  // the median per image pair resists points whose views disagree for other
  // reasons (misregistration, occlusion mistakes, specular spots). A
  // weighted least-squares fit of log-gains to those medians, with their
  // mean fixed at 0, follows (direct solve: the system is images x images).
  std::unordered_map<uint64_t, std::vector<float>> pair_ratios;
  for (size_t p = 0; p < num_points; ++p) {
    for (uint32_t a = offset[p]; a < offset[p + 1]; ++a) {
      for (uint32_t b = a + 1; b < offset[p + 1]; ++b) {
        uint16_t i = obs[a].image, j = obs[b].image;
        float r = obs[a].log_lum - obs[b].log_lum;
        if (i == j) continue;
        if (i > j) std::swap(i, j), r = -r;
        pair_ratios[uint64_t(i) * num_images + j].push_back(r);
      }
    }
  }
  std::vector<int> shared(num_images, 0);
  struct PairMedian {
    uint16_t i, j;
    double ratio, weight;
  };
  std::vector<PairMedian> pairs;
  for (auto& [key, ratios] : pair_ratios) {
    if (ratios.size() < static_cast<size_t>(options.min_shared_points) / 4 + 1) continue;
    const uint16_t i = static_cast<uint16_t>(key / num_images);
    const uint16_t j = static_cast<uint16_t>(key % num_images);
    shared[i] += static_cast<int>(ratios.size());
    shared[j] += static_cast<int>(ratios.size());
    const double w = std::sqrt(static_cast<double>(ratios.size()));
    pairs.push_back({i, j, Quantile(std::move(ratios), 0.5), w});
  }
  std::vector<bool> estimated(num_images, false);
  for (size_t i = 0; i < num_images; ++i) estimated[i] = shared[i] >= options.min_shared_points;
  // Images that share no points (e.g. cameras looking at opposite sides of
  // a street) form separate components; each gets its own gauge: the mean
  // log-gain of a component is 0.
  std::vector<size_t> parent(num_images);
  for (size_t i = 0; i < num_images; ++i) parent[i] = i;
  auto find = [&](size_t i) {
    while (parent[i] != i) i = parent[i] = parent[parent[i]];
    return i;
  };
  for (const PairMedian& pm : pairs)
    if (estimated[pm.i] && estimated[pm.j]) parent[find(pm.i)] = find(pm.j);
  // Normal equations of sum w (g_i - g_j - r_ij)^2 + sum over components (sum g)^2.
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(num_images, num_images);
  Eigen::VectorXd rhs = Eigen::VectorXd::Zero(num_images);
  for (const PairMedian& pm : pairs) {
    if (!estimated[pm.i] || !estimated[pm.j]) continue;
    A(pm.i, pm.i) += pm.weight, A(pm.j, pm.j) += pm.weight;
    A(pm.i, pm.j) -= pm.weight, A(pm.j, pm.i) -= pm.weight;
    rhs(pm.i) += pm.weight * pm.ratio, rhs(pm.j) -= pm.weight * pm.ratio;
  }
  for (size_t i = 0; i < num_images; ++i) {
    if (!estimated[i]) A(i, i) = 1;  // pinned at log-gain 0
    for (size_t j = 0; j < num_images; ++j)
      if (estimated[i] && estimated[j] && find(i) == find(j)) A(i, j) += 1.0;
  }
  const Eigen::VectorXd solution = A.ldlt().solve(rhs);
  std::vector<float> log_gain(num_images, 0.0f);
  for (size_t i = 0; i < num_images; ++i)
    if (estimated[i] && std::isfinite(solution(i))) log_gain[i] = static_cast<float>(solution(i));
  for (size_t i = 0; i < num_images; ++i) gains[i] = std::exp(log_gain[i]);
  return gains;
}

}  // namespace limner
