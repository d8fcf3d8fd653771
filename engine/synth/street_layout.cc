#include "engine/synth/street_layout.h"

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include "engine/synth/synth_random.h"

namespace limner::synth {
namespace {

Color Hsv(double h, double s, double v) {
  h = h - std::floor(h);
  const double c = v * s;
  const double hp = h * 6.0;
  const double x = c * (1 - std::abs(std::fmod(hp, 2.0) - 1));
  double r = 0, g = 0, b = 0;
  switch (static_cast<int>(hp) % 6) {
    case 0:
      r = c, g = x;
      break;
    case 1:
      r = x, g = c;
      break;
    case 2:
      g = c, b = x;
      break;
    case 3:
      g = x, b = c;
      break;
    case 4:
      r = x, b = c;
      break;
    default:
      r = c, b = x;
      break;
  }
  const double m = v - c;
  return Color(static_cast<float>(255 * (r + m)), static_cast<float>(255 * (g + m)),
               static_cast<float>(255 * (b + m)));
}

float Luma(const Color& c) { return 0.299f * c.x() + 0.587f * c.y() + 0.114f * c.z(); }

const char* const kShopWords[] = {"BAKERY", "CAFE",  "HOTEL", "PHARMACY", "BOOKS", "LIMNER",
                                  "MARKET", "PIZZA", "BANK",  "FLOWERS",  "OPTIC", "BAR 24",
                                  "SHOES",  "DELI",  "TOYS",  "GARAGE",   "POST",  "KEBAB"};
const char* const kRoadWords[] = {"P", "30", "BUS", "STOP", "50", "NO", "TAXI", "1"};

class Layout {
 public:
  Layout(double path_length, uint64_t seed)
      : length_(path_length), rng_(StreamKey(seed, Stream::kScene)) {}

  Scene Build() {
    scene_.ground_seed = static_cast<uint32_t>(rng_.Next());
    scene_.road_half_width = 4.0;
    const double x_begin = -14.0, x_end = length_ + 14.0;
    for (int side : {+1, -1}) {
      double x = x_begin - rng_.Uniform(0, 4);
      while (x < x_end) {
        const double width = rng_.Uniform(8, 18);
        AddBuilding(side, x, x + width);
        x += width;
        if (rng_.Bernoulli(0.35) && x < x_end) {
          const double gap = rng_.Uniform(1.2, 3.0);
          AddRearBuilding(side, x - 1.0, x + gap + 1.0);
          x += gap;
        }
      }
    }
    AddEndBuilding(length_ + 24.0, length_ + 32.0, 0);
    AddEndBuilding(-32.0, -24.0, 1);
    AddStreetFurniture();
    scene_.crosswalk_x = {length_ * 0.3, length_ * 0.72};
    const int manholes = std::max(1, static_cast<int>(length_ / 20));
    for (int i = 0; i < manholes; ++i) {
      for (int attempt = 0; attempt < 20; ++attempt) {
        const Eigen::Vector2d m(rng_.Uniform(3, length_ - 3), rng_.Uniform(-3.0, 3.0));
        bool ok = std::abs(m.y()) > 0.6;
        for (double cx : scene_.crosswalk_x) ok = ok && std::abs(m.x() - cx) > 2.5;
        if (ok) {
          scene_.manholes.push_back(m);
          break;
        }
      }
    }
    scene_.BuildIndex(2.5);
    return std::move(scene_);
  }

 private:
  int AddBox(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, Material m, int style,
             const Color& a = Color(128, 128, 128), const Color& b = Color(200, 200, 200)) {
    Primitive p;
    p.shape = Shape::kBox;
    p.material = m;
    p.style = style;
    p.lo = lo;
    p.hi = hi;
    p.center = 0.5 * (lo + hi);
    p.color_a = a;
    p.color_b = b;
    p.seed = static_cast<uint32_t>(rng_.Next());
    scene_.prims.push_back(p);
    return static_cast<int>(scene_.prims.size()) - 1;
  }

  void AddCylinder(double x, double y, double r, double z0, double z1, Material m, const Color& a,
                   const Color& b) {
    Primitive p;
    p.shape = Shape::kCylinder;
    p.material = m;
    p.lo = Eigen::Vector3d(x - r, y - r, z0);
    p.hi = Eigen::Vector3d(x + r, y + r, z1);
    p.center = Eigen::Vector3d(x, y, 0.5 * (z0 + z1));
    p.radius = r;
    p.color_a = a;
    p.color_b = b;
    p.seed = static_cast<uint32_t>(rng_.Next());
    scene_.prims.push_back(p);
  }

  void AddSphere(const Eigen::Vector3d& c, double r, Material m, const Color& a, const Color& b) {
    Primitive p;
    p.shape = Shape::kSphere;
    p.material = m;
    p.lo = c - Eigen::Vector3d::Constant(r);
    p.hi = c + Eigen::Vector3d::Constant(r);
    p.center = c;
    p.radius = r;
    p.color_a = a;
    p.color_b = b;
    p.seed = static_cast<uint32_t>(rng_.Next());
    scene_.prims.push_back(p);
  }

  FacadeStyle RandomFacade(int street_face, double face_width, double height) {
    FacadeStyle f;
    f.street_face = street_face;
    const double kind = rng_.Uniform();
    if (kind < 0.4) {
      f.wall = FacadeStyle::kBrick;
      f.wall_a = Hsv(rng_.Uniform(-0.02, 0.1), rng_.Uniform(0.45, 0.75), rng_.Uniform(0.45, 0.78));
      f.wall_b = Color(205, 200, 188) * static_cast<float>(rng_.Uniform(0.8, 1.0));
    } else if (kind < 0.8) {
      f.wall = FacadeStyle::kPlaster;
      f.wall_a = Hsv(rng_.Uniform(), rng_.Uniform(0.15, 0.45), rng_.Uniform(0.7, 0.93));
      f.wall_b = f.wall_a * 0.8f;
    } else {
      f.wall = FacadeStyle::kStone;
      f.wall_a = Hsv(rng_.Uniform(0.06, 0.16), rng_.Uniform(0.08, 0.25), rng_.Uniform(0.6, 0.82));
      f.wall_b = f.wall_a * static_cast<float>(rng_.Uniform(0.78, 0.9));
    }
    static const Color kFrames[] = {Color(236, 236, 230), Color(32, 72, 48),  Color(92, 58, 32),
                                    Color(30, 30, 32),    Color(40, 62, 125), Color(150, 30, 30)};
    f.frame = kFrames[rng_.UniformInt(6)];
    f.trim = Hsv(rng_.Uniform(), rng_.Uniform(0.0, 0.35), rng_.Uniform(0.75, 0.96));
    f.glass = Color(26, 36, 50) * static_cast<float>(rng_.Uniform(0.8, 1.25));
    f.plinth = Color(82, 80, 86) * static_cast<float>(rng_.Uniform(0.7, 1.3));
    f.shutters = f.wall == FacadeStyle::kPlaster && rng_.Bernoulli(0.5);
    f.shutter = Hsv(rng_.Uniform(), rng_.Uniform(0.4, 0.75), rng_.Uniform(0.35, 0.7));
    f.floor_h = rng_.Uniform(2.9, 3.5);
    f.win_w = rng_.Uniform(0.9, 1.4);
    f.win_sill = rng_.Uniform(0.8, 1.0);
    f.win_h = std::min(rng_.Uniform(1.3, 1.8), f.floor_h - f.win_sill - 0.3);
    f.win_pitch = f.win_w + rng_.Uniform(0.9, 1.8) + (f.shutters ? 0.9 : 0.0);
    const int n = std::max(1, static_cast<int>((face_width - 0.8 - f.win_w) / f.win_pitch) + 1);
    f.win_offset = 0.5 * (face_width - (n - 1) * f.win_pitch - f.win_w);
    f.shop = rng_.Bernoulli(0.6);
    f.shop_w = rng_.Uniform(2.2, 3.5);
    f.shop_pitch = f.shop_w + rng_.Uniform(0.8, 1.6);
    const int ns = std::max(1, static_cast<int>((face_width - 1.0 - f.shop_w) / f.shop_pitch) + 1);
    f.shop_offset = 0.5 * (face_width - (ns - 1) * f.shop_pitch - f.shop_w);
    return f;
  }

  // Face-local u (along the face as a viewer outside reads it) to world x/y.
  // Returns the world interval of u in [u0, u1] on a face of box [lo, hi].
  static void FaceToWorld(int face, const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, double u0,
                          double u1, double* w0, double* w1) {
    switch (face) {
      case 2:  // normal -y: u = x - lo.x
        *w0 = lo.x() + u0, *w1 = lo.x() + u1;
        break;
      case 3:  // normal +y: u = hi.x - x
        *w0 = hi.x() - u1, *w1 = hi.x() - u0;
        break;
      case 0:  // normal -x: u = hi.y - y
        *w0 = hi.y() - u1, *w1 = hi.y() - u0;
        break;
      default:  // normal +x: u = y - lo.y
        *w0 = lo.y() + u0, *w1 = lo.y() + u1;
        break;
    }
  }

  std::string RandomText(const char* const* words, int n) { return words[rng_.UniformInt(n)]; }

  void AddSign(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, int face,
               const std::string& text, bool road_sign) {
    SignStyle s;
    s.text = text;
    s.face = face;
    if (road_sign) {
      static const Color kBg[] = {Color(20, 60, 160), Color(190, 25, 30), Color(245, 200, 20),
                                  Color(240, 240, 236)};
      static const Color kFg[] = {Color(245, 245, 245), Color(250, 250, 250), Color(20, 20, 20),
                                  Color(200, 20, 25)};
      const int k = rng_.UniformInt(4);
      s.bg = kBg[k];
      s.fg = kFg[k];
    } else {
      s.bg = Hsv(rng_.Uniform(), rng_.Uniform(0.45, 0.95), rng_.Uniform(0.25, 0.95));
      if (Luma(s.bg) > 120) {
        s.fg = rng_.Bernoulli(0.5) ? Color(22, 22, 28) : Hsv(rng_.Uniform(), 0.8, 0.35);
      } else {
        s.fg = rng_.Bernoulli(0.6) ? Color(248, 244, 230) : Color(250, 210, 40);
      }
    }
    scene_.signs.push_back(s);
    AddBox(lo, hi, Material::kSign, static_cast<int>(scene_.signs.size()) - 1, s.bg, s.fg);
  }

  void AddChecker(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, int face) {
    static const Color kPairs[][2] = {
        {Color(245, 210, 20), Color(20, 20, 24)},   {Color(200, 30, 35), Color(245, 245, 240)},
        {Color(30, 70, 190), Color(250, 150, 30)},  {Color(40, 160, 70), Color(200, 40, 160)},
        {Color(20, 170, 190), Color(90, 20, 40)},   {Color(240, 240, 240), Color(30, 30, 30)},
        {Color(150, 90, 200), Color(230, 230, 90)},
    };
    CheckerStyle c;
    c.face = face;
    for (int q = 0; q < 4; ++q) {
      const int k = rng_.UniformInt(7);
      c.a[q] = kPairs[k][0];
      c.b[q] = kPairs[k][1];
    }
    scene_.checkers.push_back(c);
    AddBox(lo, hi, Material::kChecker, static_cast<int>(scene_.checkers.size()) - 1);
  }

  // A protrusion of `depth` from the street face of [lo, hi] covering face
  // u in [u0, u1] and z in [z0, z1].
  void Protrusion(int face, const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, double u0,
                  double u1, double z0, double z1, double depth, Eigen::Vector3d* plo,
                  Eigen::Vector3d* phi) {
    double w0, w1;
    FaceToWorld(face, lo, hi, u0, u1, &w0, &w1);
    *plo = Eigen::Vector3d(0, 0, z0);
    *phi = Eigen::Vector3d(0, 0, z1);
    const int along = face >= 2 ? 0 : 1;  // axis running along the face
    const int normal_axis = face / 2;
    (*plo)[along] = w0;
    (*phi)[along] = w1;
    if (face & 1) {
      (*plo)[normal_axis] = hi[normal_axis];
      (*phi)[normal_axis] = hi[normal_axis] + depth;
    } else {
      (*plo)[normal_axis] = lo[normal_axis] - depth;
      (*phi)[normal_axis] = lo[normal_axis];
    }
  }

  void AddBuilding(int side, double x0, double x1) {
    const double setback = rng_.Uniform(7.6, 10.0);
    const double depth = rng_.Uniform(6, 10);
    double height = rng_.Uniform(6, 15);
    Eigen::Vector3d lo(x0, 0, 0), hi(x1, 0, 0);
    if (side > 0) {
      lo.y() = setback, hi.y() = setback + depth;
    } else {
      lo.y() = -setback - depth, hi.y() = -setback;
    }
    const int face = side > 0 ? 2 : 3;
    const double width = x1 - x0;
    FacadeStyle f = RandomFacade(face, width, height);
    const int floors = std::max(2, static_cast<int>(height / f.floor_h));
    height = floors * f.floor_h + rng_.Uniform(0.3, 0.8);
    hi.z() = height;
    scene_.facades.push_back(f);
    AddBox(lo, hi, Material::kBuilding, static_cast<int>(scene_.facades.size()) - 1);

    Eigen::Vector3d plo, phi;
    // Shop sign above the ground floor.
    if (rng_.Bernoulli(f.shop ? 0.8 : 0.35) && width > 4.5) {
      const double w = rng_.Uniform(2.5, std::min(6.0, width - 1.5));
      const double u0 = rng_.Uniform(0.6, width - 0.6 - w);
      const double h = rng_.Uniform(0.55, 0.8);
      const double z1 = f.floor_h - 0.08;
      Protrusion(face, lo, hi, u0, u0 + w, z1 - h, z1, rng_.Uniform(0.08, 0.16), &plo, &phi);
      AddSign(plo, phi, face, RandomText(kShopWords, 18), false);
    }
    // Checker panel on the ground floor or between upper windows.
    if (rng_.Bernoulli(0.45) && width > 4.0) {
      const double s = rng_.Uniform(1.2, 2.0);
      const double u0 = rng_.Uniform(0.4, width - 0.4 - s);
      const bool upper = rng_.Bernoulli(0.4);
      const double z0 =
          upper ? f.floor_h + 0.5 : rng_.Uniform(0.45, std::max(0.5, f.floor_h - 1.0 - s));
      Protrusion(face, lo, hi, u0, u0 + s, z0, z0 + s, 0.03, &plo, &phi);
      AddChecker(plo, phi, face);
    }
    // Balconies in front of some upper windows.
    if (rng_.Bernoulli(0.35)) {
      const int cols = std::max(1, static_cast<int>((width - 0.8 - f.win_w) / f.win_pitch) + 1);
      const Color panel = Hsv(rng_.Uniform(), rng_.Uniform(0.1, 0.6), rng_.Uniform(0.5, 0.9));
      const Color rail(35, 36, 40);
      int placed = 0;
      for (int fl = 1; fl < floors && placed < 4; ++fl) {
        for (int c = 0; c < cols && placed < 4; ++c) {
          if (!rng_.Bernoulli(0.3)) continue;
          const double u0 = f.win_offset + c * f.win_pitch - 0.3;
          Protrusion(face, lo, hi, std::max(0.05, u0), std::min(width - 0.05, u0 + f.win_w + 0.6),
                     fl * f.floor_h, fl * f.floor_h + 1.0, 0.8, &plo, &phi);
          AddBox(plo, phi, Material::kBalcony, face, panel, rail);
          ++placed;
        }
      }
    }
  }

  void AddRearBuilding(int side, double x0, double x1) {
    Eigen::Vector3d lo(x0, 0, 0), hi(x1, 0, rng_.Uniform(5, 12));
    if (side > 0) {
      lo.y() = 12, hi.y() = 19;
    } else {
      lo.y() = -19, hi.y() = -12;
    }
    const int face = side > 0 ? 2 : 3;
    FacadeStyle f = RandomFacade(face, x1 - x0, hi.z());
    f.shop = false;
    scene_.facades.push_back(f);
    AddBox(lo, hi, Material::kBuilding, static_cast<int>(scene_.facades.size()) - 1);
  }

  void AddEndBuilding(double x0, double x1, int face) {
    Eigen::Vector3d lo(x0, -22, 0), hi(x1, 22, rng_.Uniform(8, 14));
    FacadeStyle f = RandomFacade(face, hi.y() - lo.y(), hi.z());
    scene_.facades.push_back(f);
    AddBox(lo, hi, Material::kBuilding, static_cast<int>(scene_.facades.size()) - 1);
    Eigen::Vector3d plo, phi;
    Protrusion(face, lo, hi, 17, 27, f.floor_h - 0.9, f.floor_h - 0.1, 0.12, &plo, &phi);
    AddSign(plo, phi, face, RandomText(kShopWords, 18), false);
  }

  void AddStreetFurniture() {
    std::vector<double> pole_x;
    static const Color kBands[] = {Color(200, 30, 30), Color(240, 200, 20), Color(30, 70, 180),
                                   Color(240, 120, 20)};
    for (int side : {+1, -1}) {
      double x = rng_.Uniform(3, 8);
      while (x < length_ - 3) {
        const double y = side * rng_.Uniform(4.45, 4.75);
        const double r = rng_.Uniform(0.05, 0.085);
        const double h = rng_.Uniform(3.5, 6.0);
        AddCylinder(x, y, r, 0, h, Material::kPole, kBands[rng_.UniformInt(4)],
                    Color(108, 112, 118));
        pole_x.push_back(x);
        if (rng_.Bernoulli(0.6)) {
          const double w = rng_.Uniform(0.5, 0.75);
          const double y_near = y - side * (r + 0.01);
          Eigen::Vector3d lo(x - w / 2, std::min(y_near, y_near - side * 0.04), h - 0.15 - w);
          Eigen::Vector3d hi(x + w / 2, std::max(y_near, y_near - side * 0.04), h - 0.15);
          AddSign(lo, hi, side > 0 ? 2 : 3, RandomText(kRoadWords, 8), true);
        }
        x += rng_.Uniform(10, 16);
      }
      x = rng_.Uniform(6, 12);
      while (x < length_ - 2) {
        bool clear = true;
        for (double px : pole_x) clear = clear && std::abs(px - x) > 2.5;
        if (clear) {
          const double y = side * rng_.Uniform(5.0, 5.4);
          const double trunk_h = rng_.Uniform(2.2, 3.0);
          const double crown_r = rng_.Uniform(1.2, 1.8);
          AddCylinder(x, y, rng_.Uniform(0.12, 0.2), 0, trunk_h + 0.3, Material::kTrunk,
                      Color(88, 62, 44) * static_cast<float>(rng_.Uniform(0.8, 1.2)),
                      Color(50, 36, 28));
          const Color leaf =
              Hsv(rng_.Uniform(0.2, 0.36), rng_.Uniform(0.45, 0.75), rng_.Uniform(0.4, 0.62));
          AddSphere(Eigen::Vector3d(x, y, trunk_h + 0.7 * crown_r), crown_r, Material::kCrown, leaf,
                    Hsv(rng_.Uniform(0.12, 0.2), 0.6, 0.7));
        }
        x += rng_.Uniform(11, 19);
      }
    }
    // Parked cars in the parking lanes.
    const int cars = std::max(1, static_cast<int>(std::lround(length_ / 35)));
    std::vector<double> car_x;
    static const Color kCarColors[] = {Color(170, 22, 28),   Color(25, 60, 150),
                                       Color(230, 230, 225), Color(40, 40, 44),
                                       Color(200, 160, 20),  Color(30, 120, 60)};
    for (int i = 0; i < cars; ++i) {
      for (int attempt = 0; attempt < 30; ++attempt) {
        const double x = rng_.Uniform(8, std::max(9.0, length_ - 8));
        bool ok = true;
        for (double cx : car_x) ok = ok && std::abs(cx - x) > 6;
        for (double cw : {length_ * 0.3, length_ * 0.72}) ok = ok && std::abs(cw - x) > 4.5;
        if (!ok) continue;
        car_x.push_back(x);
        const int side = rng_.Bernoulli(0.5) ? 1 : -1;
        AddCar(x, side * 2.9, kCarColors[rng_.UniformInt(6)]);
        break;
      }
    }
  }

  void AddCar(double xc, double yc, const Color& body) {
    const Color dark(30, 32, 36);
    AddBox({xc - 2.15, yc - 0.9, 0.32}, {xc + 2.15, yc + 0.9, 1.12}, Material::kCarBody, 0, body,
           dark);
    AddBox({xc - 1.15, yc - 0.8, 1.12}, {xc + 1.0, yc + 0.8, 1.58}, Material::kCarCabin, 0, body,
           Color(28, 34, 46));
    for (double wx : {xc - 1.35, xc + 1.35}) {
      for (double wy : {yc - 0.93, yc + 0.67}) {
        AddBox({wx - 0.32, wy, 0.0}, {wx + 0.32, wy + 0.26, 0.64}, Material::kTire, 0,
               Color(26, 26, 28), Color(160, 160, 166));
      }
    }
    AddSign({xc - 2.17, yc - 0.26, 0.48}, {xc - 2.15, yc + 0.26, 0.60}, 0, "LMN 42", true);
    scene_.signs.back().bg = Color(240, 240, 236);
    scene_.signs.back().fg = Color(20, 20, 24);
    scene_.prims.back().color_a = scene_.signs.back().bg;
  }

  double length_;
  Rng rng_;
  Scene scene_;
};

}  // namespace

Scene BuildStreetScene(double path_length, uint64_t seed) {
  return Layout(path_length, seed).Build();
}

}  // namespace limner::synth
