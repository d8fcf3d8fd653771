// The synthetic servo-rotated LiDAR + camera rig with exact ground truth
// (`limner synth`). No public data set has a non-rigidly coupled rig with
// ground truth, so Limner makes one.
#pragma once

#include <cstdint>
#include <string>

namespace limner::synth {

struct SynthOptions {
  uint64_t seed = 1;
  uint64_t points = 1'200'000;          // accumulated map points (approximate, >= this)
  int images = 40;                      // camera images along the path
  double path_length_m = 60.0;          // 30-100 m
  double max_rotation_error_deg = 3.0;  // coarse pose error bounds
  double max_translation_error_m = 0.15;
  int width = 1280;
  int height = 1024;
  double exposure_spread = 0.10;  // per-image gain in [1-s, 1+s]
  double noise_sigma = 2.0;       // image noise, 0-255 units
  // This many images (spread evenly) are smeared along their rows by
  // motion_blur_px, as a shaken frame: few edges survive, so their own
  // alignment is rejected and only their neighbours can place them. Their
  // names go to ground_truth/motion_blurred.txt.
  int motion_blur_images = 0;
  int motion_blur_px = 24;
  // This many images (spread evenly) come out underexposed, their values
  // scaled by underexposed_gain after the noise (an exposure that lagged a
  // swing away from the sky): the contrast left is under the edge detector's
  // thresholds. Names in ground_truth/underexposed.txt.
  int underexposed_images = 0;
  double underexposed_gain = 0.15;
  double range_noise_m = 0.01;  // LiDAR range noise (1 sigma)
  // false: map.ply carries no intensity (maps from scanners or SLAM exports
  // without it), so the alignment has only the scene's depth edges.
  bool intensity = true;
  // Samples per LiDAR return (lidar_sim.h): > 1 makes big maps fast (the
  // ray casting, not the points, costs the time). Jittered samples share
  // their return's visible-image count in colors.ply.
  int densify = 1;
  bool ground_truth_visibility = true;  // per-point visible-image count in colors.ply
  int threads = 0;                      // 0 = all cores
  bool progress = true;                 // progress lines on stderr

  void Validate() const;  // throws limner::Error naming the bad option
};

struct SynthSummary {
  uint64_t points = 0;
  int images = 0;
  double seconds = 0;
};

// Writes DIR/{map.ply, camera.yaml, images/*.png, image_poses.txt (coarse),
// ground_truth/{reference_poses.txt, colors.ply, exposure.txt}}.
SynthSummary WriteSynthBundle(const std::string& out_dir, const SynthOptions& options);

}  // namespace limner::synth
