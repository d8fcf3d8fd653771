#include "engine/synth/synthetic_scene.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>

namespace limner {
namespace {

struct Box {
  Eigen::Vector3d lo, hi;
  int texture;  // 0 ground, 1 facade, 2 pole, 3 car, 4 far building, 5 uniform wall
  double base;
};

double Frac(double x) { return x - std::floor(x); }

// Surface intensity (0..255) of a point on a box, shared by LiDAR and image.
double Texture(const Box& b, const Eigen::Vector3d& p) {
  switch (b.texture) {
    case 0: {  // asphalt with lane lines, a dashed centre line and a stop bar
      const double ys[3] = {-3.6, 0.0, 3.6};
      for (double y : ys) {
        const bool dashed = y == 0.0;
        if (std::fabs(p.y() - y) < 0.09 && (!dashed || Frac(p.x() / 6.0) < 0.5)) return 210;
      }
      if (p.x() > 14.0 && p.x() < 14.5 && std::fabs(p.y()) < 3.6) return 200;
      return b.base;
    }
    case 1: {  // facade with windows on a 3 m x 3 m grid
      const double along = std::fabs(p.x()) > 0 ? p.x() : p.y();
      const double u = Frac(along / 3.0), v = Frac(p.z() / 3.0);
      if (p.z() > 1.0 && u > 0.25 && u < 0.7 && v > 0.3 && v < 0.8) return 40;
      if (p.z() < 0.5) return 90;
      return b.base;
    }
    case 3: {  // car: dark windows on the upper half
      return p.z() > 1.0 ? 35 : b.base;
    }
    case 4: {  // far building with horizontal bands
      return Frac(p.z() / 4.0) < 0.3 ? 60 : b.base;
    }
    default:
      return b.base;
  }
}

bool IntersectBox(const Box& b, const Eigen::Vector3d& o, const Eigen::Vector3d& d, double* t) {
  double t0 = 1e-6, t1 = std::numeric_limits<double>::infinity();
  for (int a = 0; a < 3; ++a) {
    if (std::fabs(d[a]) < 1e-12) {
      if (o[a] < b.lo[a] || o[a] > b.hi[a]) return false;
      continue;
    }
    double ta = (b.lo[a] - o[a]) / d[a], tb = (b.hi[a] - o[a]) / d[a];
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta);
    t1 = std::min(t1, tb);
    if (t0 > t1) return false;
  }
  *t = t0;
  return true;
}

std::vector<Box> StreetBoxes(bool featureless) {
  std::vector<Box> boxes;
  if (featureless) {
    boxes.push_back({{8, -60, -60}, {8.2, 60, 60}, 5, 128});
    return boxes;
  }
  boxes.push_back({{-5, -14, -0.05}, {60, 14, 0.0}, 0, 70});  // ground
  boxes.push_back({{4, 6.5, 0}, {44, 9, 11}, 1, 165});        // left facade
  boxes.push_back({{3, -9.5, 0}, {41, -7, 8}, 1, 140});       // right facade
  boxes.push_back({{46, -14, 0}, {48, 14, 16}, 4, 120});      // far building
  boxes.push_back({{9, 3.9, 0}, {9.2, 4.1, 5.5}, 2, 45});     // poles
  boxes.push_back({{17, -4.3, 0}, {17.2, -4.1, 6}, 2, 230});
  boxes.push_back({{26, 4.4, 0}, {26.25, 4.65, 6}, 2, 50});
  boxes.push_back({{12, -5.8, 0}, {16.3, -4, 1.5}, 3, 190});  // parked boxes
  boxes.push_back({{22, 4.8, 0}, {26.5, 6.5, 1.6}, 3, 95});
  boxes.push_back({{6.5, -6.6, 0}, {7.5, -5.6, 2.2}, 3, 215});  // a kiosk
  return boxes;
}

// Cars that moved between the scan and the image: the first `n` are only in
// the LiDAR's boxes, the next `n` only in the image's.
void AddMovingCars(int n, std::vector<Box>* lidar_boxes, std::vector<Box>* image_boxes) {
  for (int k = 0; k < 2 * n; ++k) {
    const double x = 8.0 + 5.5 * (k / 2) + (k % 2) * 2.5;
    const double y = (k % 2) ? 2.2 : -3.0;
    const Box car{{x, y - 0.9, 0}, {x + 4.2, y + 0.9, 1.5}, 3, (k % 2) ? 200.0 : 60.0};
    (k < n ? lidar_boxes : image_boxes)->push_back(car);
  }
}

struct SceneSink {
  Scene* scene;
  const Rigid3d* camera_from_world;
  std::mt19937* rng;
  std::normal_distribution<double>* noise;
  bool uncorrelated;
  uint32_t id = 0;
  void Add(const Box& b, const Eigen::Vector3d& p, const Eigen::Vector3f& normal, double spacing) {
    const Eigen::Vector3d pc = *camera_from_world * p;
    if (pc.z() < 0.5 || pc.z() > 70) return;  // behind or far beyond the view
    std::uniform_real_distribution<double> any(0, 255);
    scene->point_ids.push_back(id++);
    scene->positions.push_back((p - scene->origin).cast<float>());
    scene->normals.push_back(normal);
    scene->spacing.push_back(static_cast<float>(spacing));
    scene->intensity.push_back(
        static_cast<float>(uncorrelated ? any(*rng) : Texture(b, p) + 3 * (*noise)(*rng)));
  }
};

// One revolution of a spinning LiDAR at `origin`: `beams` rings over +-15 deg
// of elevation, 0.2 deg azimuth steps over the half space in front (+x).
void ScanBeams(const std::vector<Box>& boxes, const Eigen::Vector3d& origin, int beams,
               SceneSink* sink) {
  const double az_step = 0.2 * M_PI / 180;
  for (int r = 0; r < beams; ++r) {
    const double el = (-15.0 + 30.0 * (r + 0.5) / beams) * M_PI / 180;
    for (double az = -M_PI / 2; az < M_PI / 2; az += az_step) {
      const Eigen::Vector3d d(std::cos(el) * std::cos(az), std::cos(el) * std::sin(az),
                              std::sin(el));
      double best = std::numeric_limits<double>::infinity();
      const Box* hit = nullptr;
      for (const Box& b : boxes) {
        double t;
        if (IntersectBox(b, origin, d, &t) && t < best && t < 100) best = t, hit = &b;
      }
      if (!hit) continue;
      const Eigen::Vector3d p = origin + best * d;
      // The face hit: the box coordinate closest to its bound.
      Eigen::Vector3f normal = Eigen::Vector3f::Zero();
      double closest = std::numeric_limits<double>::infinity();
      for (int a = 0; a < 3; ++a) {
        for (int side = 0; side < 2; ++side) {
          const double e = std::fabs(p[a] - (side ? hit->hi[a] : hit->lo[a]));
          if (e < closest) closest = e, normal.setZero(), normal[a] = side ? 1.0f : -1.0f;
        }
      }
      sink->Add(*hit, p, normal, best * az_step);
    }
  }
}

}  // namespace

SyntheticAlignScene MakeSyntheticAlignScene(const SyntheticAlignOptions& o) {
  SyntheticAlignScene s;
  Camera& c = s.camera;
  c.name = "synthetic";
  c.width = o.width;
  c.height = o.height;
  c.fx = c.fy = o.focal;
  c.cx = 0.5 * o.width + 3.3;
  c.cy = 0.5 * o.height - 2.1;
  c.dist = {-0.12, 0.05, 4e-4, -3e-4, 0, 0, 0, 0};
  c.Finalize();
  // Camera at 1.6 m looking down world +x, slightly yawed and pitched down.
  Eigen::Matrix3d R;
  R.col(0) = Eigen::Vector3d(0, -1, 0);
  R.col(1) = Eigen::Vector3d(0, 0, -1);
  R.col(2) = Eigen::Vector3d(1, 0, 0);
  const Eigen::Quaterniond tilt(Eigen::AngleAxisd(0.06, Eigen::Vector3d::UnitX()) *
                                Eigen::AngleAxisd(0.04, Eigen::Vector3d::UnitY()));
  s.world_from_camera = Rigid3d(Eigen::Quaterniond(R) * tilt, Eigen::Vector3d(0.3, -0.4, 1.6));

  std::vector<Box> boxes = StreetBoxes(o.featureless);
  std::vector<Box> image_boxes = boxes;
  AddMovingCars(o.moving_cars, &boxes, &image_boxes);
  std::mt19937 rng(o.seed);
  std::normal_distribution<double> noise(0, 1);

  // LiDAR points: a jittered grid on every box face, spacing from the area.
  double area = 0;
  for (const Box& b : boxes) {
    const Eigen::Vector3d e = b.hi - b.lo;
    area += 2 * (e.x() * e.y() + e.y() * e.z() + e.x() * e.z());
  }
  // The ground and facades far outside the view would waste points: the
  // budget counts what lies roughly in front of the camera.
  const double spacing = std::sqrt(0.5 * area / std::max<size_t>(1, o.points));
  s.scene.origin = Eigen::Vector3d(10, 0, 0);
  std::uniform_real_distribution<double> jitter(-0.3, 0.3);
  const Rigid3d cw = s.world_from_camera.Inverse();
  SceneSink sink{&s.scene, &cw, &rng, &noise, o.uncorrelated_intensity};
  if (o.beams > 0) ScanBeams(boxes, s.world_from_camera.translation, o.beams, &sink);
  for (const Box& b : boxes) {
    if (o.beams > 0) break;
    for (int axis = 0; axis < 3; ++axis) {
      for (int side = 0; side < 2; ++side) {
        const int a1 = (axis + 1) % 3, a2 = (axis + 2) % 3;
        const double len1 = b.hi[a1] - b.lo[a1], len2 = b.hi[a2] - b.lo[a2];
        const int n1 = std::max(1, static_cast<int>(len1 / spacing));
        const int n2 = std::max(1, static_cast<int>(len2 / spacing));
        Eigen::Vector3f normal = Eigen::Vector3f::Zero();
        normal[axis] = side ? 1.0f : -1.0f;
        for (int i = 0; i <= n1; ++i) {
          for (int j = 0; j <= n2; ++j) {
            Eigen::Vector3d p;
            p[axis] = side ? b.hi[axis] : b.lo[axis];
            p[a1] = std::clamp(b.lo[a1] + (i + jitter(rng)) * len1 / n1, b.lo[a1], b.hi[a1]);
            p[a2] = std::clamp(b.lo[a2] + (j + jitter(rng)) * len2 / n2, b.lo[a2], b.hi[a2]);
            sink.Add(b, p, normal, spacing);
          }
        }
      }
    }
  }

  // Image: one ray per pixel through the distortion model, 2x2 supersampled.
  s.bgr.assign(static_cast<size_t>(c.width) * c.height * 3, 0);
  const Eigen::Matrix3d Rwc = s.world_from_camera.rotation.toRotationMatrix();
  const Eigen::Vector3d o_w = s.world_from_camera.translation;
  for (int v = 0; v < c.height; ++v) {
    for (int u = 0; u < c.width; ++u) {
      double acc = 0;
      for (int k = 0; k < 4; ++k) {
        const Eigen::Vector2d uv(u - 0.25 + 0.5 * (k & 1), v - 0.25 + 0.5 * (k >> 1));
        const Eigen::Vector3d d = Rwc * c.PixelToRay(uv);
        double best = std::numeric_limits<double>::infinity(), val = 215;  // sky
        for (const Box& b : image_boxes) {
          double t;
          if (IntersectBox(b, o_w, d, &t) && t < best) {
            best = t;
            val = Texture(b, o_w + t * d);
          }
        }
        acc += val;
      }
      const double g = std::clamp(acc / 4 + o.noise_sigma * noise(rng), 0.0, 255.0);
      uint8_t* px = &s.bgr[(static_cast<size_t>(v) * c.width + u) * 3];
      px[0] = px[1] = px[2] = static_cast<uint8_t>(std::lround(g));
    }
  }
  return s;
}

}  // namespace limner
