// Reliability score of a color candidate: the product of three decaying
// terms, exp(-theta/theta95) * exp(-d/d95) * exp(-e/e95), each normalized by
// the 95th percentile of that term over the session's candidates, times a
// penalty for depth edges and the image border.
#pragma once

#include <vector>

#include "engine/color/candidate.h"

namespace limner {

struct ScoreOptions {
  // 95th percentiles; a value <= 0 means "compute from the candidates".
  double incidence95_deg = 0;
  double range95_m = 0;
  double reprojection95_px = 0;
  float edge_penalty = 0.25f;   // factor for kCandidateAtDepthEdge
  float border_penalty = 0.5f;  // factor for kCandidateNearBorder
  void Validate() const;
};

struct ScoreNormalizers {
  double incidence95_deg = 1;
  double range95_m = 1;
  double reprojection95_px = 1;
};

// 95th percentiles over every candidate of every image, where not overridden.
ScoreNormalizers ComputeNormalizers(const std::vector<CandidateList>& candidates,
                                    const ScoreOptions& options);

// ComputeNormalizers fed one image's candidates at a time (the store path
// never holds them all): given the total count up front it keeps the same
// deterministic subsample, so Finish() returns exactly what
// ComputeNormalizers returns on the same lists in the same image order.
class NormalizerAccumulator {
 public:
  explicit NormalizerAccumulator(size_t total_candidates);
  void Add(const CandidateList& candidates);  // images in session order
  // Throws unless exactly total_candidates were added.
  ScoreNormalizers Finish(const ScoreOptions& options);

 private:
  size_t total_ = 0, stride_ = 1, seen_ = 0;
  std::vector<float> incidence_, range_, reprojection_;
};

void ScoreCandidateList(const ScoreNormalizers& n, const ScoreOptions& options,
                        CandidateList* candidates);

float ScoreCandidate(const Candidate& c, const ScoreNormalizers& n, const ScoreOptions& options);

void ScoreCandidates(const ScoreNormalizers& n, const ScoreOptions& options,
                     std::vector<CandidateList>* candidates, int threads);

// The q-quantile (0..1) of values (copied); 0 for an empty input.
double Quantile(std::vector<float> values, double q);

}  // namespace limner
