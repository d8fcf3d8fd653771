#include "engine/synth/lidar_sim.h"

#include <algorithm>
#include <cmath>

#include "engine/core/check.h"
#include "engine/synth/synth_random.h"
#include "engine/synth/synth_texture.h"

namespace limner::synth {
namespace {

// The map stores float coordinates and colors.ply must hold exactly the same
// values. GCC 12's SLP vectorizer drops a double->float->double round trip
// (even p.cast<float>().cast<double>()) at -O3 or with -march=native; a
// volatile float forces the rounding.
Eigen::Vector3d RoundToFloat(const Eigen::Vector3d& p) {
  volatile float f[3] = {static_cast<float>(p.x()), static_cast<float>(p.y()),
                         static_cast<float>(p.z())};
  return Eigen::Vector3d(f[0], f[1], f[2]);
}

}  // namespace

LidarSimulator::LidarSimulator(const Scene& scene, const RigPath& rig, const LidarSpec& spec,
                               double range_noise_m, uint64_t seed)
    : scene_(scene),
      rig_(rig),
      spec_(spec),
      range_noise_m_(range_noise_m),
      key_(StreamKey(seed, Stream::kLidar)) {
  LIMNER_CHECK(spec.beams >= 2 && spec.firings_per_revolution > 0 && spec.revolutions_per_s > 0,
               "invalid LiDAR spec");
  const double firings =
      std::floor(rig.duration() * spec.revolutions_per_s * spec.firings_per_revolution);
  total_beams_ = static_cast<uint64_t>(firings) * static_cast<uint64_t>(spec.beams);
  for (int b = 0; b < spec.beams; ++b) {
    const double el = (spec.elevation_min_deg +
                       (spec.elevation_max_deg - spec.elevation_min_deg) * b / (spec.beams - 1)) *
                      M_PI / 180.0;
    beam_cos_sin_.emplace_back(std::cos(el), std::sin(el));
  }
  set_stride(1.0);
}

double LidarSimulator::beams_per_second() const {
  return spec_.revolutions_per_s * spec_.firings_per_revolution * spec_.beams;
}

uint64_t LidarSimulator::WindowStart(uint64_t j) const {
  return static_cast<uint64_t>(std::ceil(static_cast<double>(j) * stride_));
}

void LidarSimulator::set_stride(double stride) {
  LIMNER_CHECK(stride >= 1.0 && std::isfinite(stride), "LiDAR stride must be >= 1, got " << stride);
  stride_ = stride;
  uint64_t j = static_cast<uint64_t>(std::floor(static_cast<double>(total_beams_) / stride));
  while (WindowStart(j + 1) <= total_beams_) ++j;
  while (j > 0 && WindowStart(j) > total_beams_) --j;
  kept_beams_ = j;
}

void LidarSimulator::set_densify(int k) {
  LIMNER_CHECK(k >= 1 && k <= 1000, "LiDAR densify must be in [1, 1000], got " << k);
  densify_ = k;
}

uint64_t LidarSimulator::BeamIndex(uint64_t j) const {
  const uint64_t a = WindowStart(j), b = WindowStart(j + 1);
  const uint64_t len = b > a ? b - a : 1;
  const uint64_t pick = static_cast<uint64_t>(ToUnit(HashKey(key_, j, 11)) * len);
  return a + std::min(pick, len - 1);
}

void LidarSimulator::AppendJittered(const Hit& hit, const Eigen::Vector3d& origin,
                                    const Eigen::Vector3d& dir, double t, uint64_t i, int k,
                                    LidarPoints* out) const {
  const uint64_t key = HashKey(key_, i, 1000 + static_cast<uint64_t>(k));
  // Uniform in a disc of the beam footprint (~0.2 deg: the firing step) in
  // the surface's tangent plane, so the extra samples fill the gaps between
  // beams instead of piling up on the return.
  const Eigen::Vector3d& n = hit.normal;
  const Eigen::Vector3d t1 = (std::abs(n.z()) < 0.9 ? n.cross(Eigen::Vector3d::UnitZ())
                                                    : n.cross(Eigen::Vector3d::UnitX()))
                                 .normalized();
  const Eigen::Vector3d t2 = n.cross(t1);
  const double radius = std::max(0.005, hit.t * 0.0035);
  const double rho = radius * std::sqrt(ToUnit(SplitMix64(key ^ 0x51ull)));
  const double phi = 2 * M_PI * ToUnit(SplitMix64(key ^ 0x52ull));
  Hit h = hit;
  // A sample that would leave its primitive (past a box edge, a pole's end)
  // is pulled back towards the return: a map must not grow fringes in the air.
  for (double f = 1.0; f > 0.1; f *= 0.5) {
    Eigen::Vector3d q = hit.point + f * rho * (std::cos(phi) * t1 + std::sin(phi) * t2);
    if (hit.prim >= 0) {
      const Primitive& p = scene_.prims[hit.prim];
      if (p.shape == Shape::kCylinder && hit.face == 0) {  // side: back onto the radius
        Eigen::Vector2d r(q.x() - p.center.x(), q.y() - p.center.y());
        if (r.norm() > 1e-9) r /= r.norm();
        q.x() = p.center.x() + p.radius * r.x();
        q.y() = p.center.y() + p.radius * r.y();
        h.normal = Eigen::Vector3d(r.x(), r.y(), 0);
      } else if (p.shape == Shape::kSphere) {
        const Eigen::Vector3d r = q - p.center;
        if (r.norm() > 1e-9) {
          h.normal = r / r.norm();
          q = p.center + p.radius * h.normal;
        }
      }
      const Eigen::Vector3d eps = Eigen::Vector3d::Constant(1e-6);
      if ((q.array() < (p.lo - eps).array()).any() || (q.array() > (p.hi + eps).array()).any()) {
        h.normal = hit.normal;
        if (f > 0.2) continue;
        q = hit.point;
      }
    }
    h.point = q;
    break;
  }
  const double range = (h.point - origin).norm();
  const Eigen::Vector3d ray = (h.point - origin) / std::max(range, 1e-9);
  const Eigen::Vector3d p = h.point + range_noise_m_ * HashGaussian(key ^ 0x1234567ull) * ray;
  out->positions.push_back(RoundToFloat(p));
  const SurfaceSample s = Shade(scene_, h);
  const double cos_inc = std::abs(dir.dot(hit.normal));
  const double lum = Luminance(s.rgb) / 255.0;
  const double falloff = 1.0 - 0.3 * std::min(1.0, range / spec_.max_range_m);
  const double intensity =
      255.0 * (0.6 * lum + 0.4 * s.reflectivity) * (0.35 + 0.65 * cos_inc) * falloff +
      4.0 * HashGaussian(key ^ 0xABCDEFull);
  out->intensity.push_back(static_cast<float>(std::clamp(intensity, 0.0, 255.0)));
  out->timestamp.push_back(t);
  Rgb rgb;
  for (int c = 0; c < 3; ++c) {
    rgb[c] = static_cast<uint8_t>(std::clamp(std::lround(s.rgb[c]), 0L, 255L));
  }
  out->true_rgb.push_back(rgb);
}

template <bool kFull>
uint64_t LidarSimulator::Run(uint64_t j0, uint64_t j1, LidarPoints* out) const {
  j1 = std::min(j1, kept_beams_);
  const double firing_dt = 1.0 / (spec_.revolutions_per_s * spec_.firings_per_revolution);
  const uint64_t beams = static_cast<uint64_t>(spec_.beams);
  uint64_t last_firing = ~0ull;
  Rigid3d pose;
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();
  double t = 0, cos_az = 1, sin_az = 0;
  uint64_t returns = 0;
  Hit hit;
  for (uint64_t j = j0; j < j1; ++j) {
    const uint64_t i = BeamIndex(j);
    const uint64_t firing = i / beams;
    const int beam = static_cast<int>(i % beams);
    if (firing != last_firing) {
      last_firing = firing;
      t = static_cast<double>(firing) * firing_dt;
      pose = rig_.WorldFromLidar(t);
      rotation = pose.rotation.toRotationMatrix();
      const double az = 2 * M_PI * static_cast<double>(firing % spec_.firings_per_revolution) /
                        spec_.firings_per_revolution;
      cos_az = std::cos(az);
      sin_az = std::sin(az);
    }
    const Eigen::Vector2d& cs = beam_cos_sin_[beam];
    const Eigen::Vector3d dir =
        rotation * Eigen::Vector3d(cs.x() * cos_az, cs.x() * sin_az, cs.y());
    if (!scene_.Intersect(pose.translation, dir, spec_.max_range_m, &hit)) continue;
    if (hit.t < spec_.min_range_m) continue;
    const double cos_inc = std::abs(dir.dot(hit.normal));
    const uint64_t key = HashKey(key_, i);
    if (ToUnit(SplitMix64(key)) < spec_.drop_probability || cos_inc < 0.03) continue;
    ++returns;
    if (!kFull) continue;
    const double range = hit.t + range_noise_m_ * HashGaussian(key ^ 0x1234567ull);
    const Eigen::Vector3d p = pose.translation + range * dir;
    out->positions.push_back(RoundToFloat(p));
    const SurfaceSample s = Shade(scene_, hit);
    const double lum = Luminance(s.rgb) / 255.0;
    const double falloff = 1.0 - 0.3 * std::min(1.0, hit.t / spec_.max_range_m);
    double intensity =
        255.0 * (0.6 * lum + 0.4 * s.reflectivity) * (0.35 + 0.65 * cos_inc) * falloff +
        4.0 * HashGaussian(key ^ 0xABCDEFull);
    out->intensity.push_back(static_cast<float>(std::clamp(intensity, 0.0, 255.0)));
    out->timestamp.push_back(t);
    Rgb rgb;
    for (int c = 0; c < 3; ++c) {
      rgb[c] = static_cast<uint8_t>(std::clamp(std::lround(s.rgb[c]), 0L, 255L));
    }
    out->true_rgb.push_back(rgb);
    for (int k = 1; k < densify_; ++k) AppendJittered(hit, pose.translation, dir, t, i, k, out);
  }
  return returns * static_cast<uint64_t>(densify_);
}

uint64_t LidarSimulator::CountReturns(uint64_t j0, uint64_t j1) const {
  return Run<false>(j0, j1, nullptr);
}

void LidarSimulator::Simulate(uint64_t j0, uint64_t j1, LidarPoints* out) const {
  Run<true>(j0, j1, out);
}

}  // namespace limner::synth
