// Renders the images the synthetic camera takes: distorted as a real camera
// records them (each pixel's ray is the undistorted ray through it), the
// exact albedo of the first surface hit, 2x2 rotated-grid supersampling,
// per-image exposure gain and Gaussian noise.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <opencv2/core.hpp>
#include <vector>

#include "engine/core/camera.h"
#include "engine/core/rigid3.h"
#include "engine/synth/synth_scene.h"

namespace limner::synth {

// A plumb_bob camera like a typical 1280x1024 machine-vision camera with a
// wide lens (fx ~ 900 at 1280 px, scaled with the width). Finalized.
Camera MakeSynthCamera(int width, int height);

// Unit rays (camera frame) of every sample of every pixel, computed once per
// camera through Camera::PixelToRay. Tabulated when small enough, else each
// row is computed on demand.
class PixelRays {
 public:
  PixelRays(const Camera& camera, int samples_per_pixel, int threads);
  int samples_per_pixel() const { return spp_; }
  // Rays of row v: width * spp entries, pixel-major.
  const Eigen::Vector3f* Row(int v, std::vector<Eigen::Vector3f>* scratch) const;

 private:
  void ComputeRow(int v, Eigen::Vector3f* out) const;
  const Camera& camera_;
  int spp_;
  std::vector<Eigen::Vector3f> table_;
};

struct ExposureSettings {
  double gain = 1.0;
  double noise_sigma = 0.0;
  uint64_t noise_key = 0;
};

// BGR 8-bit image (cv::imwrite order).
cv::Mat RenderImage(const Scene& scene, const Camera& camera, const PixelRays& rays,
                    const Rigid3d& world_from_camera, const ExposureSettings& exposure,
                    int threads);

}  // namespace limner::synth
