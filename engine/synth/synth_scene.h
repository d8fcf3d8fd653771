// The synthetic street as geometry: an infinite ground plane z = 0 plus
// axis-aligned boxes, vertical cylinders and spheres, each tagged with a
// material and a style the texture functions read. Ray casting walks a
// uniform 2D grid over (x, y) front to back (Amanatides-Woo) with early exit.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <vector>

namespace limner::synth {

using Color = Eigen::Vector3f;  // albedo, 0-255 per channel

enum class Shape : uint8_t { kBox, kCylinder, kSphere };

enum class Material : uint8_t {
  kBuilding,  // facade style: bricks/plaster/tiles, window grid, shop front
  kSign,      // sign style: block letters on a board
  kChecker,   // checker panel at four scales
  kBalcony,   // solid parapet with railing bars
  kPole,
  kTrunk,
  kCrown,
  kCarBody,
  kCarCabin,
  kTire,
};

// Face of a box hit: 2 * axis + (1 if the max side, 0 if the min side).
// Cylinders: 0 side, 1 top cap. Spheres: 0.
struct Hit {
  double t = 0;
  int prim = -1;  // -1: the ground plane
  int face = 0;
  Eigen::Vector3d point = Eigen::Vector3d::Zero();
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();
};

struct Primitive {
  Shape shape = Shape::kBox;
  Material material = Material::kBuilding;
  int style = -1;                // index into the scene's table for the material
  Eigen::Vector3d lo, hi;        // bounds (for a box: the box)
  Eigen::Vector3d center;        // cylinder: axis at (x, y), z unused; sphere: centre
  double radius = 0;             // cylinder, sphere
  Color color_a{128, 128, 128};  // palette for the simple materials
  Color color_b{200, 200, 200};
  uint32_t seed = 0;  // texture seed
};

struct FacadeStyle {
  enum Wall : uint8_t { kBrick, kPlaster, kStone };
  Wall wall = kPlaster;
  Color wall_a, wall_b;  // bricks / mortar, plaster / -, stone tone 1 / tone 2
  Color frame, trim, glass, plinth, shutter;
  int street_face = 2;  // the face with windows
  double floor_h = 3.2;
  double win_w = 1.2, win_h = 1.6, win_sill = 0.9, win_pitch = 2.6, win_offset = 0.8;
  bool shutters = false;
  bool shop = false;
  double shop_pitch = 4.0, shop_w = 3.0, shop_offset = 0.8;
};

struct SignStyle {
  std::string text;
  Color bg, fg;
  int face = 2;  // the face carrying the text
};

struct CheckerStyle {
  int face = 2;
  Color a[4], b[4];  // per quadrant
};

struct Scene {
  std::vector<Primitive> prims;
  std::vector<FacadeStyle> facades;
  std::vector<SignStyle> signs;
  std::vector<CheckerStyle> checkers;
  // Ground markings.
  double road_half_width = 4.0;
  std::vector<double> crosswalk_x;
  std::vector<Eigen::Vector2d> manholes;
  uint32_t ground_seed = 0;

  // Builds the grid index; call after the primitives are final.
  void BuildIndex(double cell_size = 2.5);

  // First hit with t in (1e-6, t_max); fills *hit and returns true.
  bool Intersect(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, double t_max,
                 Hit* hit) const;
  // True when anything is hit with t in (1e-6, t_max) (shadow-ray query).
  bool Occluded(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, double t_max) const;

  // Stable id of the surface a hit lies on: 0 ground, prim + 1 otherwise.
  static int SurfaceId(const Hit& hit) { return hit.prim + 1; }

  Eigen::Vector3d bounds_lo = Eigen::Vector3d::Zero(), bounds_hi = Eigen::Vector3d::Zero();

 private:
  template <bool kAnyHit>
  bool Trace(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, double t_max,
             Hit* hit) const;

  double cell_ = 1;
  int nx_ = 0, ny_ = 0;
  std::vector<uint32_t> cell_begin_;  // CSR offsets, nx_ * ny_ + 1, cell (ix, iy) = iy * nx_ + ix
  std::vector<uint32_t> cell_items_;
};

}  // namespace limner::synth
