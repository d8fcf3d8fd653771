#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "engine/color/exposure.h"
#include "engine/color/merge.h"
#include "engine/color/scoring.h"
#include "engine/core/check.h"

namespace limner {
namespace {

Candidate Make(uint32_t point, uint16_t image, uint8_t gray, float inc, float range, float reproj,
               uint8_t flags = 0) {
  Candidate c{};
  c.point = point;
  c.image = image;
  c.rgb[0] = c.rgb[1] = c.rgb[2] = gray;
  c.incidence_deg = inc;
  c.range_m = range;
  c.reprojection_px = reproj;
  c.flags = flags;
  return c;
}

TEST(Scoring, NormalizersAreThe95thPercentiles) {
  std::vector<CandidateList> lists(2);
  for (int i = 0; i < 100; ++i) lists[i % 2].push_back(Make(i, i % 2, 0, i + 1, 2 * (i + 1), 0.5f));
  const ScoreNormalizers n = ComputeNormalizers(lists, ScoreOptions{});
  EXPECT_NEAR(n.incidence95_deg, 95.0, 1.0);
  EXPECT_NEAR(n.range95_m, 190.0, 2.0);
  EXPECT_NEAR(n.reprojection95_px, 0.5, 1e-6);
}

TEST(Scoring, OverridesWinAndZeroPercentileFallsBack) {
  std::vector<CandidateList> lists(1);
  lists[0].push_back(Make(0, 0, 0, 10, 5, 0));
  ScoreOptions o;
  o.range95_m = 42;
  const ScoreNormalizers n = ComputeNormalizers(lists, o);
  EXPECT_DOUBLE_EQ(n.range95_m, 42);
  EXPECT_DOUBLE_EQ(n.reprojection95_px, 1.0);  // all-zero term: a neutral scale
}

TEST(Scoring, ProductOfDecayingTermsWithPenalties) {
  ScoreNormalizers n;
  n.incidence95_deg = 40, n.range95_m = 20, n.reprojection95_px = 2;
  ScoreOptions o;
  const Candidate c = Make(0, 0, 0, 20, 10, 1);
  EXPECT_NEAR(ScoreCandidate(c, n, o), std::exp(-0.5) * std::exp(-0.5) * std::exp(-0.5), 1e-6);
  // Each term decays: worse angle, range or error never scores higher.
  EXPECT_LT(ScoreCandidate(Make(0, 0, 0, 30, 10, 1), n, o), ScoreCandidate(c, n, o));
  EXPECT_LT(ScoreCandidate(Make(0, 0, 0, 20, 15, 1), n, o), ScoreCandidate(c, n, o));
  EXPECT_LT(ScoreCandidate(Make(0, 0, 0, 20, 10, 3), n, o), ScoreCandidate(c, n, o));
  const Candidate edge = Make(0, 0, 0, 20, 10, 1, kCandidateAtDepthEdge);
  EXPECT_NEAR(ScoreCandidate(edge, n, o), o.edge_penalty * ScoreCandidate(c, n, o), 1e-7);
  const Candidate border = Make(0, 0, 0, 20, 10, 1, kCandidateNearBorder);
  EXPECT_NEAR(ScoreCandidate(border, n, o), o.border_penalty * ScoreCandidate(c, n, o), 1e-7);
}

// Three images see point 0; images 1 and 2 see point 1; nobody sees point 2.
std::vector<CandidateList> ThreeViews() {
  std::vector<CandidateList> lists(3);
  lists[0].push_back(Make(0, 0, 100, 60, 30, 1));
  lists[1].push_back(Make(0, 1, 200, 5, 5, 1));
  lists[2].push_back(Make(0, 2, 30, 30, 10, 1));
  lists[1].push_back(Make(1, 1, 10, 50, 20, 1));
  lists[2].push_back(Make(1, 2, 90, 10, 8, 1));
  ScoreNormalizers n;
  n.incidence95_deg = 45, n.range95_m = 25, n.reprojection95_px = 1;
  ScoreCandidates(n, ScoreOptions{}, &lists, 1);
  return lists;
}

TEST(Merge, ReliabilityTakesTheBestScore) {
  const MergedColors m = MergeCandidates(3, ThreeViews(), {}, MergeMode::kReliability);
  EXPECT_EQ(m.image_id[0], 1);
  EXPECT_EQ(m.rgb[0][0], 200);
  EXPECT_EQ(m.image_id[1], 2);
  EXPECT_EQ(m.rgb[1][1], 90);
  EXPECT_EQ(m.image_id[2], -1);
  EXPECT_EQ(m.colored, 2u);
  EXPECT_GT(m.score[0], 0.0f);
  EXPECT_EQ(m.score[2], 0.0f);
}

TEST(Merge, FirstTakesTheEarliestImage) {
  const MergedColors m = MergeCandidates(3, ThreeViews(), {}, MergeMode::kFirst);
  EXPECT_EQ(m.image_id[0], 0);
  EXPECT_EQ(m.rgb[0][2], 100);
  EXPECT_EQ(m.image_id[1], 1);
  EXPECT_EQ(m.rgb[1][0], 10);
}

TEST(Merge, MeanAveragesAllViews) {
  const MergedColors m = MergeCandidates(3, ThreeViews(), {}, MergeMode::kMean);
  EXPECT_EQ(m.rgb[0][0], 110);  // (100 + 200 + 30) / 3
  EXPECT_EQ(m.rgb[1][0], 50);   // (10 + 90) / 2
  EXPECT_EQ(m.image_id[0], 1);  // provenance: the best contributor
}

TEST(Merge, ReliabilityIsOrderIndependent) {
  auto lists = ThreeViews();
  const MergedColors a = MergeCandidates(3, lists, {}, MergeMode::kReliability);
  std::reverse(lists[2].begin(), lists[2].end());
  std::swap(lists[0], lists[2]);  // images visited in another order
  for (auto& c : lists[0]) c.image = 0;
  const MergedColors b = MergeCandidates(3, lists, {}, MergeMode::kReliability);
  EXPECT_EQ(a.rgb, b.rgb);
}

TEST(Merge, GainsDivideColors) {
  const MergedColors m =
      MergeCandidates(3, ThreeViews(), {1.0f, 2.0f, 1.0f}, MergeMode::kReliability);
  EXPECT_EQ(m.rgb[0][0], 100);  // 200 / 2
  EXPECT_THROW(MergeCandidates(3, ThreeViews(), {1.0f}, MergeMode::kMean), Error);
}

TEST(Merge, ParsesModeNames) {
  EXPECT_EQ(ParseMergeMode("first"), MergeMode::kFirst);
  EXPECT_STREQ(MergeModeName(ParseMergeMode("mean")), "mean");
  EXPECT_THROW(ParseMergeMode("median"), Error);
}

// Candidates of `points` points seen by images of gains `truth`: albedo
// uniform in [lo, hi], each point seen by a subset of the images, noise of
// sigma `noise` gray levels.
std::vector<CandidateList> GainViews(const std::vector<float>& truth, uint32_t points,
                                     unsigned seed, int lo, int hi, float noise_sigma) {
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> albedo(lo, hi);
  std::normal_distribution<float> noise(0, noise_sigma);
  std::vector<CandidateList> lists(truth.size());
  for (uint32_t p = 0; p < points; ++p) {
    const int a = albedo(rng);
    for (size_t i = 0; i < truth.size(); ++i) {
      if ((p + i) % 3 == 0) continue;
      const float v = std::clamp(a * truth[i] + noise(rng), 0.0f, 255.0f);
      lists[i].push_back(Make(p, i, static_cast<uint8_t>(std::lround(v)), 10, 5, 1));
    }
  }
  return lists;
}

TEST(Exposure, RecoversRelativeGains) {
  const std::vector<float> truth = {0.9f, 1.1f, 1.0f, 0.95f, 1.05f};
  const uint32_t points = 5000;
  const std::vector<CandidateList> lists = GainViews(truth, points, 3, 40, 180, 1.5f);
  const std::vector<float> gains = EstimateExposureGains(points, lists, ExposureOptions{});
  double log_mean = 0;
  for (float g : truth) log_mean += std::log(g);
  log_mean /= truth.size();
  for (size_t i = 0; i < truth.size(); ++i)
    EXPECT_NEAR(gains[i], truth[i] / std::exp(log_mean), 0.01) << "image " << i;
  ExposureOptions off;
  off.enabled = false;
  for (float g : EstimateExposureGains(points, lists, off)) EXPECT_EQ(g, 1.0f);
}

TEST(Exposure, AFailedExposureDoesNotShiftTheOthers) {
  // Image 5 came out at 0.3 of the others' gain (a dark frame): the others
  // keep ~1 (the gauge is the mean of the images near the median; with the
  // plain mean they would all read 1.22), and the dark one reads ~0.3.
  const std::vector<float> truth = {1.0f, 1.02f, 0.98f, 1.0f, 1.01f, 0.3f};
  const uint32_t points = 5000;
  const std::vector<CandidateList> lists = GainViews(truth, points, 5, 60, 200, 1.0f);
  const std::vector<float> gains = EstimateExposureGains(points, lists, ExposureOptions{});
  for (size_t i = 0; i + 1 < truth.size(); ++i) EXPECT_NEAR(gains[i], truth[i], 0.02) << i;
  EXPECT_NEAR(gains[5], 0.3, 0.02);
}

}  // namespace
}  // namespace limner
