// A small procedural street (ground with lane markings, two facades with
// windows, poles, parked boxes, a far building) for alignment tests and
// benchmarks: a LiDAR-like Scene with intensity sampled on the surfaces and
// a ray-cast BGR image of the same surfaces through the same distorted
// camera, so the true pose is known exactly.
#pragma once

#include <cstdint>
#include <vector>

#include "engine/color/scene.h"
#include "engine/core/camera.h"
#include "engine/core/image_view.h"
#include "engine/core/rigid3.h"

namespace limner {

struct SyntheticAlignScene {
  Camera camera;
  Rigid3d world_from_camera;  // the true pose
  Scene scene;
  std::vector<uint8_t> bgr;
  ImageView view() const {
    return ImageView{bgr.data(), camera.width, camera.height,
                     static_cast<size_t>(camera.width) * 3};
  }
};

struct SyntheticAlignOptions {
  int width = 640, height = 512;
  double focal = 520;
  size_t points = 150000;    // approximate scene size
  bool featureless = false;  // one uniform wall filling the view instead of the street
  double noise_sigma = 2.0;  // image noise (0-255)
  unsigned seed = 3;
};

SyntheticAlignScene MakeSyntheticAlignScene(const SyntheticAlignOptions& options);

}  // namespace limner
