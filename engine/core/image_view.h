// A non-owning view of an 8-bit BGR image (OpenCV's layout), so headers that
// only pass pixels around need not include OpenCV.
#pragma once

#include <cstddef>
#include <cstdint>

namespace limner {

struct ImageView {
  const uint8_t* data = nullptr;
  int width = 0;
  int height = 0;
  size_t step = 0;  // bytes per row

  // Bilinear sample at (u, v) in pixel coordinates; rgb out in R, G, B order.
  // Requires 0 <= u <= width-1 and 0 <= v <= height-1.
  void SampleRgb(float u, float v, float rgb[3]) const {
    int x0 = static_cast<int>(u), y0 = static_cast<int>(v);
    if (x0 >= width - 1) x0 = width - 2;
    if (y0 >= height - 1) y0 = height - 2;
    const float fx = u - x0, fy = v - y0;
    const uint8_t* a = data + y0 * step + x0 * 3;
    const uint8_t* b = a + step;
    const float w00 = (1 - fx) * (1 - fy), w01 = fx * (1 - fy), w10 = (1 - fx) * fy, w11 = fx * fy;
    for (int c = 0; c < 3; ++c) {
      rgb[2 - c] = w00 * a[c] + w01 * a[c + 3] + w10 * b[c] + w11 * b[c + 3];
    }
  }
};

}  // namespace limner
