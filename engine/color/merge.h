// Stage 4: one color per point from its candidates. The three modes use the
// same candidates and differ only in the rule, for comparison:
//   reliability  the highest score wins (order independent; ties -> lower image)
//   first        the first image (in session order) that sees the point wins
//   mean         the average of all visible views (R3LIVE / Open3D style)
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "engine/color/candidate.h"
#include "engine/core/point_cloud.h"

namespace limner {

enum class MergeMode { kReliability, kFirst, kMean };

MergeMode ParseMergeMode(const std::string& name);  // throws on unknown names
const char* MergeModeName(MergeMode mode);

struct MergedColors {
  std::vector<Rgb> rgb;
  // The chosen candidate's image (for mean: the best-scored contributor), -1 if none.
  std::vector<int32_t> image_id;
  std::vector<float> score;  // the chosen candidate's score (mean: the best score)
  size_t colored = 0;
};

// gains[i] divides image i's colors (exposure compensation); empty = none.
MergedColors MergeCandidates(size_t num_points, const std::vector<CandidateList>& candidates,
                             const std::vector<float>& gains, MergeMode mode);

// One candidate's color after exposure compensation.
Rgb CompensatedColor(const Candidate& c, float gain);

}  // namespace limner
