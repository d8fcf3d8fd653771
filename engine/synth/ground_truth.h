// Ground truth of the synthetic bundle: how many images truly see each map
// point, and the writer of ground_truth/colors.ply.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "engine/core/camera.h"
#include "engine/core/point_cloud.h"
#include "engine/core/rigid3.h"
#include "engine/io/atomic_file.h"
#include "engine/synth/synth_scene.h"

namespace limner::synth {

// A point is visible in an image when it projects inside the image (through
// the distortion) and the ray from the camera centre towards it hits nothing
// closer than (distance - tolerance).
class VisibilityCounter {
 public:
  VisibilityCounter(const Scene& scene, const Camera& camera,
                    const std::vector<Rigid3d>& world_from_camera, double tolerance_m = 0.05);
  // Number of images that see p, saturated at 254.
  uint8_t Count(const Eigen::Vector3d& p) const;

 private:
  struct View {
    Eigen::Matrix3d camera_from_world;
    Eigen::Vector3d centre;
  };
  const Scene& scene_;
  const Camera& camera_;
  std::vector<View> views_;
  double tolerance_;
};

// binary_little_endian PLY: double x y z; uchar red green blue; uchar
// visible_images (255 = not computed). Exactly `rows` rows must be appended.
class ColorsPlyWriter {
 public:
  ColorsPlyWriter(const std::string& path, uint64_t rows);
  void Append(const std::vector<Eigen::Vector3d>& positions, const std::vector<Rgb>& rgb,
              const std::vector<uint8_t>& visible_images);
  void Commit();

 private:
  std::string path_;
  uint64_t rows_, written_ = 0;
  AtomicFile file_;
  std::vector<char> buffer_;
};

}  // namespace limner::synth
