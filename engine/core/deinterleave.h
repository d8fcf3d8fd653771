// xyz triples to three arrays, four points per step with SSE shuffles: the
// compiler's own stride-3 version of this loop is two floats wide and takes
// four times the instructions. Shared by the colorizer's and the
// estimator's per-point projection loops.
#pragma once

#include <emmintrin.h>

#include <cstddef>

namespace limner {

inline void DeinterleaveXyz(const float* xyz, size_t n, float* x, float* y, float* z) {
  size_t j = 0;
  for (; j + 4 <= n; j += 4) {
    const __m128 a = _mm_loadu_ps(xyz + 3 * j);      // x0 y0 z0 x1
    const __m128 b = _mm_loadu_ps(xyz + 3 * j + 4);  // y1 z1 x2 y2
    const __m128 c = _mm_loadu_ps(xyz + 3 * j + 8);  // z2 x3 y3 z3
    const __m128 b2b3c1c2 = _mm_shuffle_ps(b, c, _MM_SHUFFLE(2, 1, 3, 2));
    const __m128 a1a2b0b1 = _mm_shuffle_ps(a, b, _MM_SHUFFLE(1, 0, 2, 1));
    _mm_storeu_ps(x + j, _mm_shuffle_ps(a, b2b3c1c2, _MM_SHUFFLE(2, 0, 3, 0)));
    _mm_storeu_ps(y + j, _mm_shuffle_ps(a1a2b0b1, b2b3c1c2, _MM_SHUFFLE(3, 1, 2, 0)));
    _mm_storeu_ps(z + j, _mm_shuffle_ps(a1a2b0b1, c, _MM_SHUFFLE(3, 0, 3, 1)));
  }
  for (; j < n; ++j) x[j] = xyz[3 * j], y[j] = xyz[3 * j + 1], z[j] = xyz[3 * j + 2];
}

}  // namespace limner
