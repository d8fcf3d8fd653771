#include "engine/synth/rig_path.h"

#include <cmath>

#include "engine/synth/synth_random.h"

namespace limner::synth {
namespace {

constexpr double kDeg = M_PI / 180.0;
constexpr double kBaseHeight = 1.0;  // carrier deck above the road

}  // namespace

RigPath::RigPath(double path_length, double duration_s, uint64_t seed, ServoSpec servo)
    : length_(path_length), duration_(duration_s), servo_(servo) {
  Rng rng(StreamKey(seed, Stream::kRig));
  for (double& p : phase_) p = rng.Uniform(0, 2 * M_PI);
}

Rigid3d RigPath::WorldFromBase(double t) const {
  const double s = length_ * t / duration_;  // distance along the path
  const double k1 = 2 * M_PI / 23.0, k2 = 2 * M_PI / 7.3;
  const double y = 0.25 * std::sin(k1 * s + phase_[0]) + 0.1 * std::sin(k2 * s + phase_[1]);
  const double dy =
      0.25 * k1 * std::cos(k1 * s + phase_[0]) + 0.1 * k2 * std::cos(k2 * s + phase_[1]);
  const double z = kBaseHeight + 0.03 * std::sin(2 * M_PI * s / 11.0 + phase_[2]) +
                   0.015 * std::sin(2 * M_PI * t / 1.3 + phase_[3]);
  const double yaw = std::atan(dy) + 3.0 * kDeg * std::sin(2 * M_PI * s / 13.0 + phase_[4]);
  const double pitch = 0.8 * kDeg * std::sin(2 * M_PI * t / 2.1 + phase_[5]);
  const double roll = 0.8 * kDeg * std::sin(2 * M_PI * t / 1.7 + phase_[6]);
  const Eigen::Quaterniond q = Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) *
                               Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitY()) *
                               Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitX());
  return Rigid3d(q, Eigen::Vector3d(s, y, z));
}

double RigPath::ServoAngle(double t) const {
  return servo_.amplitude_deg * kDeg * std::sin(2 * M_PI * servo_.frequency_hz * t + phase_[7]);
}

Rigid3d RigPath::WorldFromLidar(double t) const {
  // Servo axis 1.15 m above the deck, LiDAR optical centre 6 cm off the axis.
  const Rigid3d base_from_servo(
      Eigen::Quaterniond(Eigen::AngleAxisd(ServoAngle(t), Eigen::Vector3d::UnitX())),
      Eigen::Vector3d(0.1, 0.0, 1.15));
  const Rigid3d servo_from_lidar(Eigen::Quaterniond::Identity(), Eigen::Vector3d(0, 0, 0.06));
  return WorldFromBase(t) * base_from_servo * servo_from_lidar;
}

Eigen::Quaterniond CameraOrientation(double yaw, double pitch, double roll) {
  const Eigen::Vector3d forward(std::cos(pitch) * std::cos(yaw), std::cos(pitch) * std::sin(yaw),
                                std::sin(pitch));
  const Eigen::Vector3d right = forward.cross(Eigen::Vector3d::UnitZ()).normalized();
  const Eigen::Vector3d down = forward.cross(right);
  Eigen::Matrix3d r;
  r.col(0) = right;
  r.col(1) = down;
  r.col(2) = forward;
  return Eigen::Quaterniond(r * Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitZ()));
}

std::vector<CameraShot> MakeCameraShots(const RigPath& rig, int images, uint64_t seed) {
  std::vector<CameraShot> shots(images);
  for (int i = 0; i < images; ++i) {
    Rng rng(HashKey(StreamKey(seed, Stream::kCameras), static_cast<uint64_t>(i)));
    CameraShot& shot = shots[i];
    shot.time = rig.duration() * (i + 0.5) / images;
    const Rigid3d base = rig.WorldFromBase(shot.time);
    const Eigen::Vector3d fwd = base.rotation * Eigen::Vector3d::UnitX();
    const double heading = std::atan2(fwd.y(), fwd.x());
    const int side = (i % 2 == 0) ? 1 : -1;  // +1 looks left (+y)
    const bool oblique = (i / 2) % 3 == 1;
    const double toward_forward = oblique ? rng.Uniform(20, 45) : rng.Uniform(-8, 8);
    const double yaw = heading + side * (90.0 - toward_forward) * kDeg;
    const double pitch = -rng.Uniform(3, 12) * kDeg;
    const double roll = rng.Uniform(-2, 2) * kDeg;
    const Eigen::Vector3d offset(rng.Uniform(-0.5, 0.5), rng.Uniform(-0.3, 0.3), 0);
    Eigen::Vector3d position = base.translation + base.rotation * offset;
    position.z() = rng.Uniform(1.5, 2.5);
    shot.world_from_camera = Rigid3d(CameraOrientation(yaw, pitch, roll), position);
  }
  return shots;
}

}  // namespace limner::synth
