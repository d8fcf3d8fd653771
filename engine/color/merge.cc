#include "engine/color/merge.h"

#include <algorithm>
#include <cmath>

#include "engine/core/check.h"

namespace limner {

MergeMode ParseMergeMode(const std::string& name) {
  if (name == "reliability") return MergeMode::kReliability;
  if (name == "first") return MergeMode::kFirst;
  if (name == "mean") return MergeMode::kMean;
  LIMNER_THROW("unknown merge mode '" << name << "' (expected reliability, first or mean)");
}

const char* MergeModeName(MergeMode mode) {
  switch (mode) {
    case MergeMode::kReliability:
      return "reliability";
    case MergeMode::kFirst:
      return "first";
    case MergeMode::kMean:
      return "mean";
  }
  return "?";
}

Rgb CompensatedColor(const Candidate& c, float gain) {
  Rgb out;
  for (int ch = 0; ch < 3; ++ch)
    out[ch] = static_cast<uint8_t>(std::clamp(std::lround(c.rgb[ch] / gain), 0L, 255L));
  return out;
}

MergedColors MergeCandidates(size_t num_points, const std::vector<CandidateList>& candidates,
                             const std::vector<float>& gains, MergeMode mode) {
  LIMNER_CHECK(gains.empty() || gains.size() == candidates.size(),
               "one exposure gain per image expected");
  auto gain_of = [&](size_t image) { return gains.empty() ? 1.0f : gains[image]; };
  MergedColors m;
  m.rgb.assign(num_points, Rgb{0, 0, 0});
  m.image_id.assign(num_points, -1);
  m.score.assign(num_points, 0.0f);

  // Best (or first) candidate per point; images are visited in session order.
  for (size_t i = 0; i < candidates.size(); ++i) {
    for (const Candidate& c : candidates[i]) {
      LIMNER_CHECK(c.point < num_points, "candidate for point " << c.point << " out of range");
      int32_t& id = m.image_id[c.point];
      const bool take = id < 0 || (mode != MergeMode::kFirst && c.score > m.score[c.point]);
      if (!take) continue;
      id = static_cast<int32_t>(i);
      m.score[c.point] = c.score;
      m.rgb[c.point] = CompensatedColor(c, gain_of(i));
    }
  }
  if (mode == MergeMode::kMean) {
    std::vector<float> sum(num_points * 3, 0.0f);
    std::vector<uint16_t> count(num_points, 0);
    for (size_t i = 0; i < candidates.size(); ++i) {
      const float g = gain_of(i);
      for (const Candidate& c : candidates[i]) {
        for (int ch = 0; ch < 3; ++ch) sum[c.point * 3 + ch] += c.rgb[ch] / g;
        count[c.point] = static_cast<uint16_t>(std::min(65535, count[c.point] + 1));
      }
    }
    for (size_t p = 0; p < num_points; ++p) {
      if (count[p] == 0) continue;
      for (int ch = 0; ch < 3; ++ch)
        m.rgb[p][ch] =
            static_cast<uint8_t>(std::clamp(std::lround(sum[p * 3 + ch] / count[p]), 0L, 255L));
    }
  }
  for (int32_t id : m.image_id) m.colored += id >= 0;
  return m;
}

}  // namespace limner
