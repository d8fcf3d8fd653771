// A color candidate: what one image says about one point's color, with the
// geometry that decides how far to trust it. Kept for every (point, image)
// pair that passed visibility, so merges in any mode and provenance queries
// need no recomputation.
#pragma once

#include <cstdint>
#include <vector>

namespace limner {

enum CandidateFlags : uint8_t {
  kCandidateAtDepthEdge = 1 << 0,   // near a depth discontinuity in this view
  kCandidateNearBorder = 1 << 1,    // within the image border margin
};

struct Candidate {
  uint32_t point = 0;      // source_index of the point
  uint16_t image = 0;      // index into the session's image list
  uint8_t flags = 0;       // CandidateFlags
  uint8_t rgb[3] = {0, 0, 0};
  float u = 0, v = 0;      // pixel (distorted image coordinates)
  float incidence_deg = 0; // angle between the surface normal and the viewing ray
  float range_m = 0;       // camera centre to point
  float reprojection_px = 0;
  float score = 0;         // filled by ScoreCandidates
};

using CandidateList = std::vector<Candidate>;

}  // namespace limner
