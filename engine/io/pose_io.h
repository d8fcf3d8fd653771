// Text formats for poses: image_poses.txt, TUM trajectories, images.txt and
// extrinsic.yaml (SPEC "Session bundle").
#pragma once

#include <string>
#include <vector>

#include "engine/core/rigid3.h"

namespace limner {

struct NamedPose {
  std::string name;
  Rigid3d pose;  // T_world_camera
};

struct StampedPose {
  double timestamp = 0;
  Rigid3d pose;  // T_world_sensor
};

struct ImageStamp {
  double timestamp = 0;
  std::string name;
  std::string camera;  // empty: the bundle's only camera
};

// Each parser throws limner::Error with "file:line: problem".
std::vector<NamedPose> ReadImagePoses(const std::string& path);
std::vector<NamedPose> ParseImagePoses(const std::string& text, const std::string& source);
std::vector<StampedPose> ReadTrajectory(const std::string& path);
std::vector<StampedPose> ParseTrajectory(const std::string& text, const std::string& source);
std::vector<ImageStamp> ReadImageStamps(const std::string& path);
std::vector<ImageStamp> ParseImageStamps(const std::string& text, const std::string& source);
Rigid3d ReadExtrinsicYaml(const std::string& path);  // T_sensor_camera
Rigid3d ParseExtrinsicYaml(const std::string& text, const std::string& source);

// Pose at time t by SE(3) geodesic interpolation between the neighbouring
// samples (sorted by time). Throws when t lies outside the trajectory by
// more than max_extrapolation_s.
Rigid3d InterpolateTrajectory(const std::vector<StampedPose>& trajectory, double t,
                              double max_extrapolation_s = 0.0);

std::string FormatImagePoses(const std::vector<NamedPose>& poses);

}  // namespace limner
