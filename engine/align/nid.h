// Photometric side of the alignment: the normalized information distance
// (NID, Pandey et al. 2012; Koide et al. 2023) between the LiDAR intensity of
// the visible scene points and the image gray they project onto. Both sides
// are histogram-equalized into 16 bins and binned softly (linear weights), so
// the score is continuous in the pose. Lower is better (0 = one determines
// the other, 1 = independent). It uses every visible point, not just edges,
// so it is an independent check of an edge alignment and fixes what edges
// leave weak (translation).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "engine/color/scene.h"
#include "engine/core/camera.h"
#include "engine/core/image_view.h"

namespace limner {

constexpr int kNidBins = 16;

// Gray pyramid with values mapped to continuous bin coordinates [0, B-1]
// through the image's own cumulative histogram.
class NidImagePyramid {
 public:
  // highpass_sigma_px > 0: the gray minus its Gaussian blur of that sigma
  // (full-resolution px) is binned instead of the gray itself.
  void Build(const ImageView& image, int levels, double highpass_sigma_px = 0);
  int num_levels() const { return static_cast<int>(levels_.size()); }
  struct Level {
    int width = 0, height = 0, scale = 1;
    std::vector<float> bins;  // row-major
  };
  const Level& level(int l) const { return levels_[l]; }

 private:
  std::vector<Level> levels_;
};

// Visible scene points (z-buffer culled at a pose) with their intensity as a
// rank-equalized bin coordinate.
struct NidSamples {
  std::vector<Eigen::Vector3f> local;  // Scene::positions frame
  std::vector<uint8_t> bin;            // floor of the intensity bin coordinate
  std::vector<float> frac;             // its fractional part
  size_t size() const { return local.size(); }
};

struct NidSampleOptions {
  int cell_px = 3;
  float splat_scale = 0.75f;
  int max_splat_cells = 6;
  float occlusion_tol_m = 0.2f, occlusion_tol_rel = 0.03f;
  float border_px = 4.0f;
  size_t max_points = 40000;
  // > 0: each sample's intensity minus the mean intensity of the visible
  // points within this many px of it is binned instead of the intensity.
  int local_contrast_px = 0;
};

// Empty when the scene has no intensity.
void CollectNidSamples(const Scene& scene, const Camera& camera, const Eigen::Matrix3d& R,
                       const Eigen::Vector3d& t, const NidSampleOptions& options, NidSamples* out);

struct NidValue {
  double nid = 1.0;
  size_t used = 0;  // samples that projected into the level
};

// NID of the samples seen from camera_from_local (R, t) on one level.
NidValue EvaluateNid(const NidSamples& samples, const Camera& camera, const Eigen::Matrix3f& R,
                     const Eigen::Vector3f& t, const NidImagePyramid::Level& level);

// Samples pre-projected at a base pose, for many evaluations near it: the
// distortion is linearized per sample (pixel = uv0 + J (xn - xn0)), which is
// exact to well below 0.01 px for moves of a degree and ~5x cheaper than the
// full projection, and the moved pose is a left perturbation of the base
// (p_camera = dR * p_camera_base + dt).
struct NidLinearSamples {
  std::vector<Eigen::Vector3f> pc;  // camera frame at the base pose
  std::vector<Eigen::Vector2f> xn, uv;
  std::vector<Eigen::Vector4f> J;  // row-major 2x2 d(uv)/d(xn)
  std::vector<uint8_t> bin;
  std::vector<float> frac;
  // The same per-sample values as separate arrays (pc xyz, xn xy, uv, J0..J3),
  // so EvaluateNidLinear's projection runs over whole SIMD registers.
  std::vector<float> soa[11];
  size_t size() const { return pc.size(); }
};

void PrepareNidSamples(const NidSamples& samples, const Camera& camera, const Eigen::Matrix3f& R,
                       const Eigen::Vector3f& t, NidLinearSamples* out);

NidValue EvaluateNidLinear(const NidLinearSamples& samples, const Eigen::Matrix3f& dR,
                           const Eigen::Vector3f& dt, const NidImagePyramid::Level& level);

}  // namespace limner
