// A color candidate: what one image says about one point's color, with the
// geometry that decides how far to trust it. Kept for every (point, image)
// pair that passed visibility, so merges in any mode and provenance queries
// need no recomputation.
#pragma once

#include <cstdint>
#include <vector>

#include "engine/core/default_init_allocator.h"

namespace limner {

enum CandidateFlags : uint8_t {
  kCandidateAtDepthEdge = 1 << 0,  // near a depth discontinuity in this view
  kCandidateNearBorder = 1 << 1,   // within the image border margin
};

// Trivial on purpose (no member initializers): per-image lists of a million
// candidates are sized without zero-filling. Value-initialize (`Candidate c{}`)
// when building one by hand.
struct Candidate {
  uint32_t point;         // source_index of the point
  uint16_t image;         // index into the session's image list
  uint8_t flags;          // CandidateFlags
  uint8_t rgb[3];         // as sampled, before exposure compensation
  float u, v;             // pixel (distorted image coordinates)
  float incidence_deg;    // angle between the surface normal and the viewing ray
  float range_m;          // camera centre to point
  float reprojection_px;  // the image pose's reprojection error
  float score;            // filled by ScoreCandidates
};

using CandidateList = std::vector<Candidate, DefaultInitAllocator<Candidate>>;

}  // namespace limner
