// A rendered street for the road-structure tests: a flat ground with lane
// lines, a dashed centre line and a crosswalk, two rows of dark poles
// against a bright sky, and the LiDAR points of both, seen by a camera
// 1.6 m above the road (f = 1000 px, 800 x 600, so 0.3 deg is 5 px), rolled
// and pitched a little so that neither is zero at the truth.
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

#include "engine/color/scene.h"
#include "engine/core/camera.h"
#include "engine/core/image_view.h"
#include "engine/core/rigid3.h"
#include "tests/support/street_camera.h"

namespace limner::test {

struct StreetOptions {
  bool paint = true;
  bool poles = true;
  double roll_deg = 1.2, pitch_deg = -1.5;  // of the camera at the truth
};

struct RenderedStreet {
  Camera camera;
  Rigid3d world_from_camera;  // the truth
  Scene scene;
  std::vector<uint8_t> pixels;  // BGR
  int ground_points = 0, pole_points = 0;
  ImageView view() const {
    return ImageView{pixels.data(), camera.width, camera.height,
                     static_cast<size_t>(camera.width) * 3};
  }
};

// World: x forward, y left, z up; the ground is z = 0.
inline bool PaintedRoad(double x, double y) {
  if (x < 3 || x > 45) return false;
  if (std::fabs(std::fabs(y) - 1.75) < 0.075) return true;                   // lane lines
  if (std::fabs(y) < 0.075 && std::fmod(x, 9.0) < 3.0) return true;          // dashed centre
  if (x > 12 && x < 18 && std::fabs(y) < 3 && std::fmod(x - 12, 1.0) < 0.5)  // crosswalk
    return true;
  return false;
}

inline void AddScenePoint(Scene* scene, const Eigen::Vector3d& p, const Eigen::Vector3f& n,
                          float intensity) {
  scene->point_ids.push_back(static_cast<uint32_t>(scene->size()));
  scene->positions.push_back(p.cast<float>());
  scene->normals.push_back(n);
  scene->spacing.push_back(0.08f);
  scene->intensity.push_back(intensity);
}

// A small deterministic texture on the asphalt, so intensity is not binary.
inline float AsphaltIntensity(double x, double y) {
  return 0.15f + 0.02f * static_cast<float>(std::sin(7 * x + 3 * y));
}

namespace street_internal {

constexpr double kHeight = 1.6, kPoleRadius = 0.12, kPoleTop = 6.0;

inline std::vector<Eigen::Vector2d> PoleCentres() {
  std::vector<Eigen::Vector2d> c;
  for (double x : {11.0, 17.0, 23.0, 29.0, 35.0}) {
    c.emplace_back(x, 3.6);
    c.emplace_back(x + 3, -3.6);
  }
  return c;
}

}  // namespace street_internal

inline RenderedStreet MakeRenderedStreet(const StreetOptions& o = StreetOptions()) {
  using namespace street_internal;
  RenderedStreet s;
  s.camera = CentredPinhole(800, 600, 1000);
  const double k = M_PI / 180;
  const Eigen::Quaterniond q(LevelForwardRotation() *
                             Eigen::AngleAxisd(o.roll_deg * k, Eigen::Vector3d::UnitZ()) *
                             Eigen::AngleAxisd(o.pitch_deg * k, Eigen::Vector3d::UnitX()));
  s.world_from_camera = Rigid3d(q, Eigen::Vector3d(0, 0, kHeight));
  auto add = [&](const Eigen::Vector3d& p, const Eigen::Vector3f& n, float intensity) {
    AddScenePoint(&s.scene, p, n, intensity);
  };
  for (double x = 3; x <= 45; x += 0.08)
    for (double y = -6; y <= 6; y += 0.08) {
      const bool paint = o.paint && PaintedRoad(x, y);
      add(Eigen::Vector3d(x, y, 0), Eigen::Vector3f::UnitZ(),
          paint ? 1.0f : AsphaltIntensity(x, y));
      ++s.ground_points;
    }
  const std::vector<Eigen::Vector2d> centres = PoleCentres();
  if (o.poles)
    for (const Eigen::Vector2d& c : centres)
      for (double z = 0.05; z <= kPoleTop; z += 0.1)
        for (int a = 0; a < 8; ++a) {
          const double t = a * M_PI / 4;
          const Eigen::Vector3f n(std::cos(t), std::sin(t), 0);
          add(Eigen::Vector3d(c.x() + kPoleRadius * n.x(), c.y() + kPoleRadius * n.y(), z), n,
              0.4f);
          ++s.pole_points;
        }
  // The image, ray-cast: the nearest of a pole and the ground, else sky.
  s.pixels.assign(static_cast<size_t>(s.camera.width) * s.camera.height * 3, 0);
  const Eigen::Matrix3d R = q.toRotationMatrix();
  const Eigen::Vector3d C = s.world_from_camera.translation;
  for (int v = 0; v < s.camera.height; ++v)
    for (int u = 0; u < s.camera.width; ++u) {
      const Eigen::Vector3d d = R * Eigen::Vector3d((u + 0.5 - s.camera.cx) / s.camera.fx,
                                                    (v + 0.5 - s.camera.cy) / s.camera.fy, 1.0);
      double best = std::numeric_limits<double>::infinity();
      uint8_t g = 200;  // sky
      if (d.z() < -1e-9) {
        best = kHeight / -d.z();
        const Eigen::Vector3d hit = C + best * d;
        g = o.paint && PaintedRoad(hit.x(), hit.y()) ? 210 : 70;
      }
      if (o.poles) {
        const double a = d.head<2>().squaredNorm();
        for (const Eigen::Vector2d& c : centres) {
          const Eigen::Vector2d m = C.head<2>() - c;
          const double b = m.dot(d.head<2>()),
                       disc = b * b - a * (m.squaredNorm() - kPoleRadius * kPoleRadius);
          if (disc < 0) continue;
          const double t = (-b - std::sqrt(disc)) / a;
          const double z = C.z() + t * d.z();
          if (t > 0 && t < best && z >= 0 && z <= kPoleTop) best = t, g = 40;
        }
      }
      uint8_t* px = &s.pixels[(static_cast<size_t>(v) * s.camera.width + u) * 3];
      px[0] = px[1] = px[2] = g;
    }
  return s;
}

}  // namespace limner::test
