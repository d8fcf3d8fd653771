#include "engine/color/exposure.h"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <map>

#include "engine/color/scoring.h"
#include "engine/core/check.h"

namespace limner {
namespace {

// splitmix64's finalizer: a bijection, so distinct points never tie.
uint64_t HashPoint(uint32_t point) {
  uint64_t z = point + 0x9e3779b97f4a7c15ull;
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
  return z ^ (z >> 31);
}

}  // namespace

void ExposureOptions::Validate() const {
  LIMNER_CHECK(min_shared_points >= 1, "exposure min_shared_points must be >= 1");
  LIMNER_CHECK(max_pair_samples >= 1, "exposure max_pair_samples must be >= 1");
}

bool UsableForExposure(const Candidate& c) {
  if (c.flags) return false;
  const int lum = (c.rgb[0] * 2 + c.rgb[1] * 5 + c.rgb[2]) / 8;
  return lum >= 16 && lum <= 240;
}

ExposureView MakeExposureView(const Candidate& c) {
  const float lum = 0.299f * c.rgb[0] + 0.587f * c.rgb[1] + 0.114f * c.rgb[2];
  return {c.image, std::log(lum)};
}

ExposurePairs::ExposurePairs(size_t num_images, const ExposureOptions& options)
    : num_images_(num_images), options_(options) {
  options_.Validate();
}

void ExposurePairs::AddSample(uint64_t key, Sample s, uint64_t shared) {
  Pair& p = pairs_[key];
  p.shared += shared;
  // Bottom-k by hash: the kept set is the k smallest hashes of all samples,
  // whatever order they arrive in.
  if (p.samples.size() < options_.max_pair_samples) {
    p.samples.push_back(s);
    std::push_heap(p.samples.begin(), p.samples.end());
  } else if (s.hash < p.samples.front().hash) {
    std::pop_heap(p.samples.begin(), p.samples.end());
    p.samples.back() = s;
    std::push_heap(p.samples.begin(), p.samples.end());
  }
}

void ExposurePairs::AddPoint(uint32_t point, const ExposureView* views, size_t count) {
  if (count < 2) return;
  const uint64_t hash = HashPoint(point);
  // Every pair of views of one point gives a log-ratio of the two gains.
  for (size_t a = 0; a < count; ++a) {
    for (size_t b = a + 1; b < count; ++b) {
      uint16_t i = views[a].image, j = views[b].image;
      float r = views[a].log_lum - views[b].log_lum;
      if (i == j) continue;
      if (i > j) std::swap(i, j), r = -r;
      AddSample(uint64_t(i) * num_images_ + j, {hash, r}, 1);
    }
  }
}

void ExposurePairs::Merge(ExposurePairs&& other) {
  LIMNER_CHECK(other.num_images_ == num_images_, "ExposurePairs::Merge: image counts differ");
  for (auto& [key, pair] : other.pairs_) {
    Pair& mine = pairs_[key];
    if (mine.samples.empty() && mine.shared == 0) {
      mine = std::move(pair);
      continue;
    }
    mine.shared += pair.shared;
    for (const Sample& s : pair.samples) AddSample(key, s, 0);
  }
  other.pairs_.clear();
}

std::vector<float> ExposurePairs::Solve() const {
  const size_t num_images = num_images_;
  std::vector<float> gains(num_images, 1.0f);
  // The median per image pair resists points whose views disagree for other
  // reasons (misregistration, occlusion mistakes, specular spots). A
  // weighted least-squares fit of log-gains to those medians, with their
  // mean fixed at 0, follows (direct solve: the system is images x images).
  // Pairs are visited in key order so the solve does not depend on hashing.
  std::vector<uint64_t> keys;
  for (const auto& kv : pairs_) keys.push_back(kv.first);
  std::sort(keys.begin(), keys.end());
  std::vector<int> shared(num_images, 0);
  struct PairMedian {
    uint16_t i, j;
    double ratio, weight;
  };
  std::vector<PairMedian> pairs;
  for (uint64_t key : keys) {
    const Pair& p = pairs_.at(key);
    if (p.shared < static_cast<size_t>(options_.min_shared_points) / 4 + 1) continue;
    const uint16_t i = static_cast<uint16_t>(key / num_images);
    const uint16_t j = static_cast<uint16_t>(key % num_images);
    shared[i] += static_cast<int>(p.shared);
    shared[j] += static_cast<int>(p.shared);
    const double w = std::sqrt(static_cast<double>(p.shared));
    std::vector<float> ratios(p.samples.size());
    for (size_t k = 0; k < ratios.size(); ++k) ratios[k] = p.samples[k].ratio;
    pairs.push_back({i, j, Quantile(std::move(ratios), 0.5), w});
  }
  if (pairs.empty()) return gains;
  std::vector<bool> estimated(num_images, false);
  for (size_t i = 0; i < num_images; ++i) estimated[i] = shared[i] >= options_.min_shared_points;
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
  Eigen::VectorXd solution = A.ldlt().solve(rhs);
  // The gauge: the mean log-gain of a component's images within a factor
  // 1.5 of its median, 0. A constant per component changes no pair's ratio;
  // the plain mean let a few frames of a failed exposure (a gain of 0.15)
  // lift every other image of the session by their share of it, and the
  // plain median is a noisier level than the mean on ordinary sessions.
  {
    std::map<size_t, std::vector<double>> logs;
    for (size_t i = 0; i < num_images; ++i)
      if (estimated[i] && std::isfinite(solution(i))) logs[find(i)].push_back(solution(i));
    for (auto& [root, v] : logs) {
      std::sort(v.begin(), v.end());
      const double median =
          v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
      double sum = 0;
      int n = 0;
      for (double x : v)
        if (std::abs(x - median) < std::log(1.5)) sum += x, ++n;
      const double level = sum / n;  // n >= 1: the median's neighbours are within
      for (size_t i = 0; i < num_images; ++i)
        if (estimated[i] && find(i) == root) solution(i) -= level;
    }
  }
  for (size_t i = 0; i < num_images; ++i)
    if (estimated[i] && std::isfinite(solution(i)))
      gains[i] = std::exp(static_cast<float>(solution(i)));
  return gains;
}

std::vector<float> EstimateExposureGains(size_t num_points,
                                         const std::vector<CandidateList>& candidates,
                                         const ExposureOptions& options) {
  options.Validate();
  const size_t num_images = candidates.size();
  if (!options.enabled || num_images < 2) return std::vector<float>(num_images, 1.0f);

  // Usable views grouped per point in CSR form (images in session order),
  // then fed point by point as the store path feeds them per tile.
  std::vector<uint32_t> count(num_points + 1, 0);
  for (const auto& list : candidates)
    for (const Candidate& c : list)
      if (UsableForExposure(c)) ++count[c.point + 1];
  std::vector<uint32_t> offset(num_points + 1, 0);
  for (size_t p = 0; p < num_points; ++p)
    offset[p + 1] = offset[p] + (count[p + 1] >= 2 ? count[p + 1] : 0);
  std::vector<ExposureView> views(offset[num_points]);
  std::vector<uint32_t> fill(offset.begin(), offset.end() - 1);
  for (size_t i = 0; i < num_images; ++i) {
    for (const Candidate& c : candidates[i]) {
      if (!UsableForExposure(c) || count[c.point + 1] < 2) continue;
      ExposureView v = MakeExposureView(c);
      v.image = static_cast<uint16_t>(i);
      views[fill[c.point]++] = v;
    }
  }
  ExposurePairs pairs(num_images, options);
  for (size_t p = 0; p < num_points; ++p)
    pairs.AddPoint(static_cast<uint32_t>(p), views.data() + offset[p], offset[p + 1] - offset[p]);
  return pairs.Solve();
}

}  // namespace limner
