#include "engine/synth/camera_render.h"

#include <algorithm>
#include <cmath>

#include "engine/core/check.h"
#include "engine/core/parallel.h"
#include "engine/synth/synth_random.h"
#include "engine/synth/synth_texture.h"

namespace limner::synth {
namespace {

// Rotated-grid 2x2 supersampling pattern (pixel units, around the centre).
constexpr double kRgss[4][2] = {{0.125, 0.375}, {0.375, -0.125}, {-0.125, -0.375}, {-0.375, 0.125}};

// Beyond this many samples the table would exceed ~300 MB.
constexpr size_t kMaxTabulatedSamples = size_t{25} << 20;

}  // namespace

Camera MakeSynthCamera(int width, int height) {
  Camera cam;
  cam.name = "synth_cam";
  cam.width = width;
  cam.height = height;
  const double scale = width / 1280.0;
  auto round2 = [](double v) { return std::round(v * 100.0) / 100.0; };
  cam.fx = round2(903.42 * scale);
  cam.fy = round2(902.17 * scale);
  cam.cx = round2(width / 2.0 + 6.31 * scale - 0.5);
  cam.cy = round2(height / 2.0 - 4.12 * scale - 0.5);
  cam.model = DistortionModel::kPlumbBob;
  cam.dist = {-0.2812, 0.0794, 0.00062, -0.00041, -0.0103, 0, 0, 0};
  cam.Finalize();
  return cam;
}

PixelRays::PixelRays(const Camera& camera, int samples_per_pixel, int threads)
    : camera_(camera), spp_(samples_per_pixel) {
  LIMNER_CHECK(spp_ == 1 || spp_ == 4, "samples per pixel must be 1 or 4");
  const size_t n = static_cast<size_t>(camera.width) * camera.height * spp_;
  if (n > kMaxTabulatedSamples) return;
  table_.resize(n);
  const size_t row = static_cast<size_t>(camera.width) * spp_;
  ParallelForEach(camera.height, threads, [&](int v) { ComputeRow(v, table_.data() + v * row); });
}

void PixelRays::ComputeRow(int v, Eigen::Vector3f* out) const {
  for (int u = 0; u < camera_.width; ++u) {
    for (int s = 0; s < spp_; ++s) {
      const Eigen::Vector2d uv =
          spp_ == 1 ? Eigen::Vector2d(u, v) : Eigen::Vector2d(u + kRgss[s][0], v + kRgss[s][1]);
      *out++ = camera_.PixelToRay(uv).normalized().cast<float>();
    }
  }
}

const Eigen::Vector3f* PixelRays::Row(int v, std::vector<Eigen::Vector3f>* scratch) const {
  const size_t row = static_cast<size_t>(camera_.width) * spp_;
  if (!table_.empty()) return table_.data() + v * row;
  scratch->resize(row);
  ComputeRow(v, scratch->data());
  return scratch->data();
}

cv::Mat RenderImage(const Scene& scene, const Camera& camera, const PixelRays& rays,
                    const Rigid3d& world_from_camera, const ExposureSettings& exposure,
                    int threads) {
  cv::Mat image(camera.height, camera.width, CV_8UC3);
  const Eigen::Matrix3d rotation = world_from_camera.rotation.toRotationMatrix();
  const Eigen::Vector3d origin = world_from_camera.translation;
  const int spp = rays.samples_per_pixel();
  const float inv_spp = 1.0f / spp;
  const float gain = static_cast<float>(exposure.gain);
  const float sigma = static_cast<float>(exposure.noise_sigma);
  // Rows in bands so that workers share the image.
  const int band = 8;
  const int bands = (camera.height + band - 1) / band;
  ParallelForEach(bands, threads, [&](int b) {
    std::vector<Eigen::Vector3f> scratch;
    Hit hit;
    for (int v = b * band; v < std::min(camera.height, (b + 1) * band); ++v) {
      const Eigen::Vector3f* row_rays = rays.Row(v, &scratch);
      uint8_t* out = image.ptr<uint8_t>(v);
      for (int u = 0; u < camera.width; ++u) {
        Color sum(0, 0, 0);
        for (int s = 0; s < spp; ++s) {
          const Eigen::Vector3d dir = rotation * row_rays[u * spp + s].cast<double>();
          if (scene.Intersect(origin, dir, 1e4, &hit)) {
            sum += Shade(scene, hit).rgb;
          } else {
            sum += SkyColor(dir);
          }
        }
        const uint64_t pixel_key =
            HashKey(exposure.noise_key, static_cast<uint64_t>(v) * camera.width + u);
        for (int c = 0; c < 3; ++c) {
          float value = sum[c] * inv_spp * gain;
          if (sigma > 0) value += sigma * FastGaussian(SplitMix64(pixel_key + c));
          out[3 * u + (2 - c)] = static_cast<uint8_t>(std::clamp(std::lround(value), 0L, 255L));
        }
      }
    }
  });
  return image;
}

}  // namespace limner::synth
