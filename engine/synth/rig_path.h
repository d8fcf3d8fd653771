// The moving rig: a carrier driving slowly along the street (+x) with a little
// lateral/vertical wobble and yaw changes; a servo on the carrier rolls the
// LiDAR back and forth about the forward axis while the LiDAR spins about its
// own z axis. Cameras are on the carrier, so the LiDAR-camera extrinsic
// changes with the servo angle.
#pragma once

#include <cstdint>
#include <vector>

#include "engine/core/rigid3.h"

namespace limner::synth {

struct ServoSpec {
  double amplitude_deg = 45.0;  // roll about the carrier's forward axis
  double frequency_hz = 0.25;
};

class RigPath {
 public:
  RigPath(double path_length, double duration_s, uint64_t seed, ServoSpec servo = {});

  double duration() const { return duration_; }
  double path_length() const { return length_; }

  // Carrier (base) frame: x forward, y left, z up; origin on the path.
  Rigid3d WorldFromBase(double t) const;
  double ServoAngle(double t) const;  // radians
  // LiDAR frame at time t (before its own spin): z is the spin axis.
  Rigid3d WorldFromLidar(double t) const;

 private:
  double length_, duration_;
  ServoSpec servo_;
  double phase_[8];
};

struct CameraShot {
  double time = 0;
  Rigid3d world_from_camera;  // optical frame: x right, y down, z forward
};

// Cameras along the path: alternately left/right, mostly sideways, every
// third pair oblique (20-45 deg toward forward), 1.5-2.5 m high, pitched
// slightly down.
std::vector<CameraShot> MakeCameraShots(const RigPath& rig, int images, uint64_t seed);

// Camera orientation from world heading/pitch/roll of the optical axis.
Eigen::Quaterniond CameraOrientation(double yaw, double pitch, double roll);

}  // namespace limner::synth
