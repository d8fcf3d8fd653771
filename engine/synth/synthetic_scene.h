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
  // Hard cases seen on real rigs (issue 17):
  // > 0: a single scan of a spinning LiDAR with this many beams (spread evenly
  // over +-15 deg of elevation, 0.2 deg azimuth steps) at the camera's centre,
  // instead of the dense surface sampling; `points` is then ignored.
  int beams = 0;
  // LiDAR intensity drawn at random per point: no correlation with the image.
  bool uncorrelated_intensity = false;
  // Cars parked in the street that the LiDAR saw but that had left when the
  // image was taken (in the scene only), and as many that arrived after the
  // scan (in the image only).
  int moving_cars = 0;
};

SyntheticAlignScene MakeSyntheticAlignScene(const SyntheticAlignOptions& options);

}  // namespace limner
