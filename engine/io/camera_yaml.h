// ROS camera_info YAML (camera_calibration / OpenCV output) <-> Camera.
// yaml-cpp reads it as written; cv::FileStorage refuses it without %YAML:1.0.
#pragma once

#include <string>

#include "engine/core/camera.h"

namespace limner {

// Throws limner::Error naming the file, the field and the YAML line.
Camera ReadCameraYaml(const std::string& path, const std::string& name);
Camera ParseCameraYaml(const std::string& text, const std::string& source_name,
                       const std::string& name);
std::string CameraToYaml(const Camera& camera);

}  // namespace limner
