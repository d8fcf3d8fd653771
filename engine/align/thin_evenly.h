// Deterministic thinning of a list to at most `max` entries spread evenly
// over it: the same input always keeps the same entries.
#pragma once

#include <cstddef>
#include <vector>

namespace limner {

template <typename T>
void ThinEvenly(std::vector<T>* v, size_t max) {
  if (v->size() <= max) return;
  std::vector<T> out;
  out.reserve(max);
  const double step = static_cast<double>(v->size()) / max;
  for (size_t k = 0; k < max; ++k) out.push_back((*v)[static_cast<size_t>(k * step)]);
  v->swap(out);
}

}  // namespace limner
