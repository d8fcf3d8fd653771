#include "engine/color/scoring.h"

#include <algorithm>
#include <cmath>

#include "engine/core/check.h"
#include "engine/core/parallel.h"

namespace limner {

void ScoreOptions::Validate() const {
  for (double v : {incidence95_deg, range95_m, reprojection95_px})
    LIMNER_CHECK(std::isfinite(v), "score percentile overrides must be finite");
  LIMNER_CHECK(edge_penalty >= 0 && edge_penalty <= 1, "edge_penalty must be in [0, 1]");
  LIMNER_CHECK(border_penalty >= 0 && border_penalty <= 1, "border_penalty must be in [0, 1]");
}

double Quantile(std::vector<float> values, double q) {
  if (values.empty()) return 0;
  const size_t k = std::min(values.size() - 1, static_cast<size_t>(q * (values.size() - 1) + 0.5));
  std::nth_element(values.begin(), values.begin() + k, values.end());
  return values[k];
}

NormalizerAccumulator::NormalizerAccumulator(size_t total_candidates)
    : total_(total_candidates),
      // A percentile of a few million floats is cheap; subsample beyond that.
      stride_(std::max<size_t>(1, total_candidates / 4'000'000)) {
  const size_t kept = total_ / stride_ + 1;
  incidence_.reserve(kept), range_.reserve(kept), reprojection_.reserve(kept);
}

void NormalizerAccumulator::Add(const CandidateList& candidates) {
  LIMNER_CHECK(seen_ + candidates.size() <= total_,
               "NormalizerAccumulator: more than the announced " << total_ << " candidates");
  // The candidate with global position k is kept when k % stride == 0.
  size_t k = seen_ % stride_ == 0 ? 0 : stride_ - seen_ % stride_;
  for (; k < candidates.size(); k += stride_) {
    const Candidate& c = candidates[k];
    incidence_.push_back(c.incidence_deg);
    range_.push_back(c.range_m);
    reprojection_.push_back(c.reprojection_px);
  }
  seen_ += candidates.size();
}

ScoreNormalizers NormalizerAccumulator::Finish(const ScoreOptions& options) {
  options.Validate();
  LIMNER_CHECK(seen_ == total_, "NormalizerAccumulator: " << seen_ << " candidates added, "
                                                          << total_ << " announced");
  // A zero percentile (e.g. every image at 0 px) would divide by zero; any
  // positive scale gives the same ranking when all values are equal.
  auto pick = [](double override_value, double computed, double fallback) {
    if (override_value > 0) return override_value;
    return computed > 1e-9 ? computed : fallback;
  };
  ScoreNormalizers n;
  n.incidence95_deg = pick(options.incidence95_deg, Quantile(std::move(incidence_), 0.95), 1.0);
  n.range95_m = pick(options.range95_m, Quantile(std::move(range_), 0.95), 1.0);
  n.reprojection95_px =
      pick(options.reprojection95_px, Quantile(std::move(reprojection_), 0.95), 1.0);
  return n;
}

ScoreNormalizers ComputeNormalizers(const std::vector<CandidateList>& candidates,
                                    const ScoreOptions& options) {
  options.Validate();
  size_t total = 0;
  for (const auto& list : candidates) total += list.size();
  NormalizerAccumulator acc(total);
  for (const auto& list : candidates) acc.Add(list);
  return acc.Finish(options);
}

float ScoreCandidate(const Candidate& c, const ScoreNormalizers& n, const ScoreOptions& o) {
  float s = std::exp(-(c.incidence_deg / n.incidence95_deg + c.range_m / n.range95_m +
                       c.reprojection_px / n.reprojection95_px));
  if (c.flags & kCandidateAtDepthEdge) s *= o.edge_penalty;
  if (c.flags & kCandidateNearBorder) s *= o.border_penalty;
  return s;
}

void ScoreCandidateList(const ScoreNormalizers& n, const ScoreOptions& options,
                        CandidateList* candidates) {
  for (Candidate& c : *candidates) c.score = ScoreCandidate(c, n, options);
}

void ScoreCandidates(const ScoreNormalizers& n, const ScoreOptions& options,
                     std::vector<CandidateList>* candidates, int threads) {
  ParallelFor(
      candidates->size(), threads,
      [&](size_t b, size_t e) {
        for (size_t i = b; i < e; ++i)
          for (Candidate& c : (*candidates)[i]) c.score = ScoreCandidate(c, n, options);
      },
      1);
}

}  // namespace limner
