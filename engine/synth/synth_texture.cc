#include "engine/synth/synth_texture.h"

#include <algorithm>
#include <cmath>

#include "engine/synth/glyphs.h"
#include "engine/synth/synth_random.h"

namespace limner::synth {
namespace {

inline int FloorInt(double v) { return static_cast<int>(std::floor(v)); }

inline float Smooth(float t) { return t * t * (3.0f - 2.0f * t); }

// Value noise on the unit lattice, [0, 1).
float Noise2(double x, double y, uint32_t seed) {
  const double fx = std::floor(x), fy = std::floor(y);
  const int xi = static_cast<int>(fx), yi = static_cast<int>(fy);
  const float tx = Smooth(static_cast<float>(x - fx)), ty = Smooth(static_cast<float>(y - fy));
  const float a = LatticeHash(xi, yi, 0, seed), b = LatticeHash(xi + 1, yi, 0, seed);
  const float c = LatticeHash(xi, yi + 1, 0, seed), d = LatticeHash(xi + 1, yi + 1, 0, seed);
  return (a + (b - a) * tx) + ((c + (d - c) * tx) - (a + (b - a) * tx)) * ty;
}

float Noise3(double x, double y, double z, uint32_t seed) {
  const double fx = std::floor(x), fy = std::floor(y), fz = std::floor(z);
  const int xi = static_cast<int>(fx), yi = static_cast<int>(fy), zi = static_cast<int>(fz);
  const float tx = Smooth(static_cast<float>(x - fx)), ty = Smooth(static_cast<float>(y - fy)),
              tz = Smooth(static_cast<float>(z - fz));
  float v[2];
  for (int k = 0; k < 2; ++k) {
    const float a = LatticeHash(xi, yi, zi + k, seed), b = LatticeHash(xi + 1, yi, zi + k, seed);
    const float c = LatticeHash(xi, yi + 1, zi + k, seed),
                d = LatticeHash(xi + 1, yi + 1, zi + k, seed);
    const float ab = a + (b - a) * tx, cd = c + (d - c) * tx;
    v[k] = ab + (cd - ab) * ty;
  }
  return v[0] + (v[1] - v[0]) * tz;
}

// Per-cell random value for cells of the given size, [0, 1).
inline float Grain(double x, double y, double cell, uint32_t seed) {
  return LatticeHash(FloorInt(x / cell), FloorInt(y / cell), 7, seed);
}

inline double Mod(double a, double m) { return a - m * std::floor(a / m); }

struct FaceUV {
  double u, v, w, h;
};

// Face-local coordinates: on vertical faces u runs left to right for a viewer
// outside the box, v up from the bottom; on horizontal faces (x, y).
FaceUV BoxFaceUV(const Primitive& p, int face, const Eigen::Vector3d& q) {
  FaceUV f;
  f.v = q.z() - p.lo.z();
  f.h = p.hi.z() - p.lo.z();
  switch (face) {
    case 2:
      f.u = q.x() - p.lo.x(), f.w = p.hi.x() - p.lo.x();
      break;
    case 3:
      f.u = p.hi.x() - q.x(), f.w = p.hi.x() - p.lo.x();
      break;
    case 0:
      f.u = p.hi.y() - q.y(), f.w = p.hi.y() - p.lo.y();
      break;
    case 1:
      f.u = q.y() - p.lo.y(), f.w = p.hi.y() - p.lo.y();
      break;
    default:
      f.u = q.x() - p.lo.x(), f.w = p.hi.x() - p.lo.x();
      f.v = q.y() - p.lo.y(), f.h = p.hi.y() - p.lo.y();
      break;
  }
  return f;
}

SurfaceSample Make(const Color& c, float refl) {
  SurfaceSample s;
  s.rgb = c.cwiseMax(0.0f).cwiseMin(255.0f);
  s.reflectivity = refl;
  return s;
}

SurfaceSample ShadeGround(const Scene& scene, const Eigen::Vector3d& q) {
  const double x = q.x(), y = q.y(), ay = std::abs(y);
  const uint32_t seed = scene.ground_seed;
  const double rw = scene.road_half_width;
  if (ay < rw) {
    // Manhole covers: a ring and a fine grid.
    for (const Eigen::Vector2d& m : scene.manholes) {
      const double dx = x - m.x(), dy = y - m.y();
      const double d2 = dx * dx + dy * dy;
      if (d2 < 0.36 * 0.36) {
        if (d2 > 0.31 * 0.31) return Make(Color(72, 70, 68), 0.5f);
        const bool bar = Mod(dx, 0.06) < 0.02 || Mod(dy, 0.06) < 0.02;
        return Make(bar ? Color(98, 93, 86) : Color(44, 42, 41), 0.5f);
      }
    }
    const float n1 = Noise2(x * 3, y * 3, seed);
    const float n2 = Grain(x, y, 0.04, seed);
    const float n3 = Noise2(x * 0.4, y * 0.4, seed + 7);
    float g = 60 + 16 * n1 + 14 * n2 + 20 * (n3 - 0.5f);
    if (n3 > 0.78f) g *= 0.72f;  // patched asphalt
    const Color asphalt(g, g, g * 1.07f);
    // Markings.
    bool paint = false;
    Color pc(232, 232, 226);
    if (ay < 0.075 && Mod(x, 6.0) < 3.0) paint = true;
    if (std::abs(ay - (rw - 0.35)) < 0.075) {
      paint = true;
      if (y > 0) pc = Color(232, 188, 30);
    }
    for (double cx : scene.crosswalk_x) {
      if (std::abs(x - cx) < 1.6 && ay < rw - 0.6 && Mod(y + rw - 0.6, 1.0) < 0.5) paint = true;
      const double ds = std::abs(x - cx) - 2.3;
      if (ds > 0 && ds < 0.3 && ay < rw - 0.6 && (x - cx) * y > 0) paint = true;  // stop lines
    }
    if (paint && Grain(x, y, 0.03, seed + 3) > 0.04f) {
      return Make(pc * (0.9f + 0.1f * n1), 0.85f);
    }
    return Make(asphalt, 0.08f);
  }
  if (ay < rw + 0.25) {
    return Make(Color(170, 170, 165) * (0.9f + 0.2f * Noise2(x * 5, y * 5, seed + 11)), 0.4f);
  }
  // Sidewalk pavers, 30 cm with grout.
  const double tile = 0.3, grout = 0.015;
  const int tx = FloorInt(x / tile), ty = FloorInt(y / tile);
  const double fx = x - tx * tile, fy = y - ty * tile;
  if (fx < grout || fy < grout) return Make(Color(118, 114, 108), 0.3f);
  const float h = LatticeHash(tx, ty, 2, seed);
  Color c =
      h < 0.5f ? Color(152, 98, 82) : (h < 0.8f ? Color(142, 142, 138) : Color(180, 164, 130));
  c *= 0.88f + 0.22f * Noise2(x * 8, y * 8, seed + 5);
  return Make(c, 0.3f);
}

Color WallColor(const FacadeStyle& s, double u, double z, uint32_t seed, float* refl) {
  switch (s.wall) {
    case FacadeStyle::kBrick: {
      const double bh = 0.075, bl = 0.25, mortar = 0.015;
      const int row = FloorInt(z / bh);
      const double fz = z - row * bh;
      const double uu = u + ((row & 1) ? 0.5 * bl : 0.0);
      const int col = FloorInt(uu / bl);
      const double fu = uu - col * bl;
      *refl = 0.35f;
      if (fz < mortar || fu < mortar) return s.wall_b * (0.9f + 0.1f * Grain(u, z, 0.01, seed));
      const float h = LatticeHash(col, row, 3, seed), h2 = LatticeHash(col, row, 4, seed);
      Color c = s.wall_a * (0.75f + 0.45f * h);
      c.x() += (h2 - 0.5f) * 30;
      c.y() += (h - 0.5f) * 10;
      return c * (0.94f + 0.12f * Grain(u, z, 0.02, seed + 1));
    }
    case FacadeStyle::kPlaster: {
      *refl = 0.5f;
      Color c = s.wall_a * (0.9f + 0.16f * Noise2(u * 1.3, z * 1.3, seed));
      c.array() += 10 * Grain(u, z, 0.02, seed) - 5;
      if (z < 1.2) c *= static_cast<float>(0.82 + 0.18 * z / 1.2);  // dirt near the street
      return c;
    }
    default: {
      *refl = 0.45f;
      const double bw = 0.6, bh = 0.4, joint = 0.012;
      const int row = FloorInt(z / bh);
      const double uu = u + ((row & 1) ? 0.3 : 0.0);
      const int col = FloorInt(uu / bw);
      if (z - row * bh < joint || uu - col * bw < joint) return s.wall_b * 0.7f;
      const float h = LatticeHash(col, row, 9, seed);
      Color c = s.wall_a + (s.wall_b - s.wall_a) * h;
      return c * (0.9f + 0.18f * Noise2(u * 6, z * 6, seed + 2));
    }
  }
}

int WindowColumns(const FacadeStyle& s, double width) {
  return std::max(1, static_cast<int>((width - 0.8 - s.win_w) / s.win_pitch) + 1);
}

Color FacadeColor(const FacadeStyle& s, const FaceUV& f, uint32_t seed, float* refl) {
  const double u = f.u, z = f.v;
  if (z < 0.35) {
    *refl = 0.25f;
    return s.plinth * (0.85f + 0.3f * Noise2(u * 8, z * 8, seed + 4));
  }
  if (z > f.h - 0.3) {
    *refl = 0.5f;
    return s.trim * (z > f.h - 0.08 ? 0.75f : 1.0f);
  }
  const int floor = FloorInt(z / s.floor_h);
  const double zf = z - floor * s.floor_h;
  if (floor >= 1 && zf < 0.16) {
    *refl = 0.5f;
    return (zf > 0.05 && Mod(u, 0.25) < 0.1) ? Color(s.trim * 0.72f) : s.trim;
  }
  if (floor == 0 && s.shop) {
    const int k = FloorInt((u - s.shop_offset) / s.shop_pitch);
    const double du = u - s.shop_offset - k * s.shop_pitch;
    const double top = s.floor_h - 0.95, bottom = 0.45, fr = 0.09;
    if (k >= 0 && s.shop_offset + k * s.shop_pitch + s.shop_w <= f.w - 0.3 + 1e-9 && du >= 0 &&
        du <= s.shop_w && zf >= bottom && zf <= top) {
      *refl = 0.05f;
      if (du < fr || du > s.shop_w - fr || zf < bottom + fr || zf > top - fr ||
          std::abs(du - 0.5 * s.shop_w) < 0.04) {
        *refl = 0.4f;
        return s.frame;
      }
      // Goods on shelves behind the glass.
      const int ci = FloorInt(du / 0.16), ri = FloorInt(zf / 0.22);
      const float h = LatticeHash(ci, ri, k, seed + 21);
      if (h > 0.62f && Mod(zf, 0.22) > 0.04) {
        const float h2 = LatticeHash(ci, ri, k, seed + 22);
        static const Color kGoods[] = {Color(200, 40, 40),   Color(230, 190, 40),
                                       Color(40, 120, 200),  Color(60, 170, 80),
                                       Color(230, 230, 220), Color(220, 110, 30)};
        return kGoods[static_cast<int>(h2 * 6) % 6] * 0.55f;
      }
      return s.glass * (0.9f + 0.5f * Noise2(u * 0.8, z * 0.6, seed + 23));
    }
  } else {
    const int cols = WindowColumns(s, f.w);
    const int k = FloorInt((u - s.win_offset) / s.win_pitch);
    const double du = u - s.win_offset - k * s.win_pitch;
    const double dz = zf - s.win_sill;
    if (k >= 0 && k < cols) {
      if (du >= -0.08 && du <= s.win_w + 0.08 && dz >= -0.1 && dz < 0) {
        *refl = 0.5f;
        return Color(214, 209, 198);
      }
      if (du >= 0 && du <= s.win_w && dz >= 0 && dz <= s.win_h) {
        const double fr = 0.07;
        if (du < fr || du > s.win_w - fr || dz < fr || dz > s.win_h - fr ||
            std::abs(du - 0.5 * s.win_w) < 0.025 || std::abs(dz - 0.62 * s.win_h) < 0.025) {
          *refl = 0.4f;
          return s.frame;
        }
        *refl = 0.05f;
        const float h = LatticeHash(k, floor, 5, seed);
        if (h < 0.35f && dz > 0.62 * s.win_h) {
          const Color curtain = h < 0.15f ? Color(215, 200, 170) : Color(170, 60, 70);
          return curtain * static_cast<float>(0.78 + 0.12 * std::sin(du * 45.0));
        }
        return s.glass * (0.75f + 0.6f * Noise2(u * 0.6 + k * 1.7, z * 0.8, seed + 6));
      }
      if (s.shutters && dz >= 0 && dz <= s.win_h &&
          ((du >= -0.45 && du <= -0.03) || (du >= s.win_w + 0.03 && du <= s.win_w + 0.45))) {
        *refl = 0.4f;
        return Mod(dz, 0.05) < 0.012 ? Color(s.shutter * 0.6f) : s.shutter;
      }
    }
  }
  return WallColor(s, u, z, seed, refl);
}

SurfaceSample ShadeBuilding(const Scene& scene, const Primitive& p, const Hit& hit) {
  const FacadeStyle& s = scene.facades[p.style];
  if (hit.face >= 4) {
    return Make(Color(96, 92, 90) * (0.85f + 0.3f * Noise2(hit.point.x(), hit.point.y(), p.seed)),
                0.2f);
  }
  const FaceUV f = BoxFaceUV(p, hit.face, hit.point);
  float refl = 0.4f;
  Color c;
  if (hit.face == s.street_face) {
    c = FacadeColor(s, f, p.seed, &refl);
  } else if (f.v < 0.35) {
    c = s.plinth;
  } else {
    c = WallColor(s, f.u, f.v, p.seed, &refl);
  }
  return Make(c, refl);
}

SurfaceSample ShadeSign(const Scene& scene, const Primitive& p, const Hit& hit) {
  const SignStyle& s = scene.signs[p.style];
  if (hit.face != s.face) return Make(s.bg * 0.8f, 0.5f);
  const FaceUV f = BoxFaceUV(p, hit.face, hit.point);
  const double border = std::min(0.04, 0.06 * f.h);
  const float n = 0.95f + 0.08f * Grain(f.u, f.v, 0.01, p.seed);
  if (f.u < border || f.u > f.w - border || f.v < border || f.v > f.h - border) {
    return Make(s.fg * n, 0.7f);
  }
  const int len = static_cast<int>(s.text.size());
  double cell = 0.62 * f.h / kGlyphRows;
  const int cells = 6 * len - 1;
  if (cells * cell > 0.88 * f.w) cell = 0.88 * f.w / cells;
  const double x0 = 0.5 * (f.w - cells * cell), y0 = 0.5 * (f.h - kGlyphRows * cell);
  const int cx = FloorInt((f.u - x0) / cell), cy = FloorInt((f.v - y0) / cell);
  bool ink = false;
  if (cx >= 0 && cx < cells && cy >= 0 && cy < kGlyphRows) {
    ink = GlyphInk(s.text[cx / 6], cx % 6, kGlyphRows - 1 - cy);
  }
  return Make((ink ? s.fg : s.bg) * n, 0.7f);
}

SurfaceSample ShadeChecker(const Scene& scene, const Primitive& p, const Hit& hit) {
  const CheckerStyle& s = scene.checkers[p.style];
  if (hit.face != s.face) return Make(Color(200, 200, 200), 0.5f);
  const FaceUV f = BoxFaceUV(p, hit.face, hit.point);
  if (f.u < 0.03 || f.u > f.w - 0.03 || f.v < 0.03 || f.v > f.h - 0.03) {
    return Make(Color(25, 25, 25), 0.3f);
  }
  static const double kSizes[4] = {0.05, 0.1, 0.2, 0.4};
  const int q = (f.u > 0.5 * f.w ? 1 : 0) + (f.v > 0.5 * f.h ? 2 : 0);
  const double size = kSizes[q];
  const bool odd = (FloorInt(f.u / size) + FloorInt(f.v / size)) & 1;
  return Make((odd ? s.a[q] : s.b[q]) * (0.96f + 0.06f * Grain(f.u, f.v, 0.01, p.seed)), 0.5f);
}

SurfaceSample ShadeBalcony(const Primitive& p, const Hit& hit) {
  if (hit.face == 5) return Make(Color(172, 168, 164), 0.4f);
  const FaceUV f = BoxFaceUV(p, hit.face, hit.point);
  if (f.v < 0.12) return Make(Color(182, 178, 172), 0.4f);
  if (f.v > f.h - 0.06 || Mod(f.u, 0.12) < 0.03) return Make(p.color_b, 0.6f);
  return Make(p.color_a * (0.92f + 0.1f * Noise2(f.u * 3, f.v * 3, p.seed)), 0.4f);
}

SurfaceSample ShadePole(const Primitive& p, const Hit& hit) {
  if (hit.face == 1) return Make(Color(60, 60, 62), 0.4f);
  const double z = hit.point.z();
  if (z >= 1.0 && z < 2.4) {
    return Make(((FloorInt((z - 1.0) / 0.2) & 1) ? Color(240, 240, 235) : p.color_a), 0.7f);
  }
  const double a = std::atan2(hit.point.y() - p.center.y(), hit.point.x() - p.center.x());
  return Make(p.color_b * (0.88f + 0.2f * Noise2(a * 3, z * 2, p.seed)), 0.6f);
}

SurfaceSample ShadeTrunk(const Primitive& p, const Hit& hit) {
  const double a = std::atan2(hit.point.y() - p.center.y(), hit.point.x() - p.center.x());
  const float n = Noise2(a * p.radius * 18, hit.point.z() * 3, p.seed);
  if (n < 0.25f) return Make(p.color_b, 0.25f);
  return Make(p.color_a * (0.6f + 0.6f * n), 0.3f);
}

SurfaceSample ShadeCrown(const Primitive& p, const Hit& hit) {
  const Eigen::Vector3d& q = hit.point;
  const float h =
      LatticeHash(FloorInt(q.x() / 0.09), FloorInt(q.y() / 0.09), FloorInt(q.z() / 0.09), p.seed);
  if (h > 0.93f) return Make(p.color_b, 0.45f);
  const float big = Noise3(q.x() * 2, q.y() * 2, q.z() * 2, p.seed + 1);
  return Make(p.color_a * (0.55f + 0.6f * h) * (0.8f + 0.35f * big), 0.45f);
}

SurfaceSample ShadeCarBody(const Primitive& p, const Hit& hit) {
  if (hit.face >= 4) return Make(p.color_a * 0.95f, 0.3f);
  const FaceUV f = BoxFaceUV(p, hit.face, hit.point);
  if (f.v < 0.16) return Make(p.color_b, 0.2f);
  if (hit.face >= 2) {
    if (std::abs(f.u - 0.4 * f.w) < 0.012 || std::abs(f.u - 0.63 * f.w) < 0.012) {
      return Make(p.color_b, 0.2f);
    }
    if (f.v > 0.55 && f.v < 0.6 &&
        (std::abs(f.u - 0.5 * f.w) < 0.08 || std::abs(f.u - 0.73 * f.w) < 0.08)) {
      return Make(Color(200, 200, 204), 0.6f);
    }
  } else {
    const bool lamp = f.v > 0.5 && f.v < 0.68 &&
                      ((f.u > 0.1 && f.u < 0.45) || (f.u > f.w - 0.45 && f.u < f.w - 0.1));
    if (lamp) return Make(hit.face == 1 ? Color(245, 245, 230) : Color(200, 20, 25), 0.9f);
    if (hit.face == 1 && f.v > 0.2 && f.v < 0.45 && f.u > 0.55 && f.u < f.w - 0.55) {
      return Make(Mod(f.v, 0.04) < 0.02 ? p.color_b : Color(90, 90, 95), 0.3f);
    }
  }
  return Make(p.color_a * static_cast<float>(0.88 + 0.16 * f.v / f.h), 0.3f);
}

SurfaceSample ShadeCarCabin(const Primitive& p, const Hit& hit) {
  if (hit.face >= 4) return Make(p.color_a, 0.3f);
  const FaceUV f = BoxFaceUV(p, hit.face, hit.point);
  const bool pillar = f.u < 0.1 || f.u > f.w - 0.1 || f.v > f.h - 0.05 ||
                      (hit.face >= 2 && std::abs(f.u - 0.52 * f.w) < 0.06);
  if (pillar) return Make(p.color_a, 0.3f);
  return Make(p.color_b * (0.8f + 0.6f * Noise2(f.u * 1.5, f.v * 1.5, p.seed)), 0.08f);
}

SurfaceSample ShadeTire(const Primitive& p, const Hit& hit) {
  const FaceUV f = BoxFaceUV(p, hit.face, hit.point);
  if (hit.face == 2 || hit.face == 3) {
    const double du = f.u - 0.5 * f.w, dv = f.v - 0.32;
    if (du * du + dv * dv < 0.17 * 0.17) {
      const double a = std::atan2(dv, du);
      return Make(Mod(a, M_PI / 3) < 0.25 ? Color(90, 90, 95) : p.color_b, 0.5f);
    }
  }
  return Make(p.color_a * (0.9f + 0.2f * Grain(f.u, f.v, 0.02, p.seed)), 0.1f);
}

}  // namespace

SurfaceSample Shade(const Scene& scene, const Hit& hit) {
  if (hit.prim < 0) return ShadeGround(scene, hit.point);
  const Primitive& p = scene.prims[hit.prim];
  switch (p.material) {
    case Material::kBuilding:
      return ShadeBuilding(scene, p, hit);
    case Material::kSign:
      return ShadeSign(scene, p, hit);
    case Material::kChecker:
      return ShadeChecker(scene, p, hit);
    case Material::kBalcony:
      return ShadeBalcony(p, hit);
    case Material::kPole:
      return ShadePole(p, hit);
    case Material::kTrunk:
      return ShadeTrunk(p, hit);
    case Material::kCrown:
      return ShadeCrown(p, hit);
    case Material::kCarBody:
      return ShadeCarBody(p, hit);
    case Material::kCarCabin:
      return ShadeCarCabin(p, hit);
    case Material::kTire:
      return ShadeTire(p, hit);
  }
  return Make(Color(255, 0, 255), 0.5f);
}

Color SkyColor(const Eigen::Vector3d& dir) {
  const float t = std::sqrt(std::clamp(static_cast<float>(dir.z()), 0.0f, 1.0f));
  const Color horizon(205, 218, 236), zenith(95, 140, 205);
  return horizon + (zenith - horizon) * t;
}

}  // namespace limner::synth
