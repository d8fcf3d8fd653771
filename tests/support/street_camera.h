// The camera the rendered-road fixtures share: an undistorted pinhole with
// its principal point at the image centre, looking along world +x with
// world +z up (a car's forward camera).
#pragma once

#include <Eigen/Geometry>

#include "engine/core/camera.h"

namespace limner {

inline Camera CentredPinhole(int width, int height, double focal_px) {
  Camera camera;
  camera.width = width;
  camera.height = height;
  camera.fx = camera.fy = focal_px;
  camera.cx = width / 2.0;
  camera.cy = height / 2.0;
  camera.Finalize();
  return camera;
}

// world_from_camera rotation of a level forward camera: its x (right) is
// world -y, its y (down) world -z, its z (forward) world +x.
inline Eigen::Quaterniond LevelForwardRotation() {
  Eigen::Matrix3d columns;
  columns << 0, 0, 1, -1, 0, 0, 0, -1, 0;
  return Eigen::Quaterniond(columns);
}

}  // namespace limner
