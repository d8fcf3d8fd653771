// A session bundle on disk (SPEC "Session bundle"), resolved into cameras,
// images with coarse poses and the map's path.
#pragma once

#include <map>
#include <string>
#include <vector>

#include "engine/core/camera.h"
#include "engine/core/rigid3.h"

namespace limner {

struct BundleImage {
  std::string name;    // file name under images/
  std::string path;    // full path
  std::string camera;  // key into Bundle::cameras
  double timestamp = 0;
  Rigid3d world_from_camera_coarse;
};

struct Bundle {
  std::string dir;
  std::string map_path;
  std::map<std::string, Camera> cameras;
  std::vector<BundleImage> images;
};

// Reads everything but the map and the image pixels; checks that every
// listed image exists and names a known camera.
Bundle LoadBundle(const std::string& dir);

}  // namespace limner
