// Hash key of a signed 2-D grid cell, for the unordered_maps that bin points
// on the ground plane (vertical_structure.cc, road_structure.cc).
#pragma once

#include <cstdint>

namespace limner {

inline int64_t CellKey(int64_t a, int64_t b) {
  // Unsigned arithmetic: shifting a negative signed value is undefined.
  return static_cast<int64_t>((static_cast<uint64_t>(a) << 32) ^ static_cast<uint32_t>(b));
}

}  // namespace limner
