// Procedural albedo of every surface of the synthetic street: a pure function
// of the hit (surface, face and point), so any surface point has an exact true
// color. Also the LiDAR reflectivity of the material at that point.
#pragma once

#include <Eigen/Core>

#include "engine/synth/synth_scene.h"

namespace limner::synth {

struct SurfaceSample {
  Color rgb{0, 0, 0};      // albedo, 0-255
  float reflectivity = 0;  // 0-1, for the LiDAR intensity
};

SurfaceSample Shade(const Scene& scene, const Hit& hit);

// Color of a ray that hits nothing.
Color SkyColor(const Eigen::Vector3d& dir);

inline float Luminance(const Color& c) { return 0.299f * c.x() + 0.587f * c.y() + 0.114f * c.z(); }

}  // namespace limner::synth
