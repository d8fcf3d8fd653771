// Small order statistics shared by the engine's stages and reports.
#pragma once

#include <algorithm>
#include <vector>

namespace limner {

// The middle value; for an even count the mean of the two middle values
// (as reports state a median). 0 for no values.
inline double Median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

// The value of rank n/2 (the upper middle for an even count), found by
// selection in O(n): for robust scales inside solvers. 0 for no values.
inline double UpperMedian(std::vector<double> v) {
  if (v.empty()) return 0;
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

}  // namespace limner
