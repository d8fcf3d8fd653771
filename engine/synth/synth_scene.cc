#include "engine/synth/synth_scene.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "engine/core/check.h"

namespace limner::synth {
namespace {

constexpr double kMinT = 1e-6;

// Slab test. The entering face is reported; rays starting inside a box do not
// hit it (no primitive is ever seen from inside).
inline bool HitBox(const Primitive& p, const Eigen::Vector3d& o, const Eigen::Vector3d& inv,
                   double t_max, double* t, int* face) {
  double t0 = -std::numeric_limits<double>::infinity();
  double t1 = std::numeric_limits<double>::infinity();
  int f = 0;
  for (int a = 0; a < 3; ++a) {
    double ta = (p.lo[a] - o[a]) * inv[a];
    double tb = (p.hi[a] - o[a]) * inv[a];
    int fa = 2 * a;
    if (ta > tb) {
      std::swap(ta, tb);
      fa = 2 * a + 1;
    }
    if (ta > t0) {
      t0 = ta;
      f = fa;
    }
    t1 = std::min(t1, tb);
    if (t0 > t1) return false;
  }
  if (t0 <= kMinT || t0 >= t_max) return false;
  *t = t0;
  *face = f;
  return true;
}

inline bool HitCylinder(const Primitive& p, const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                        double t_max, double* t, int* face) {
  const double ox = o.x() - p.center.x(), oy = o.y() - p.center.y();
  const double r2 = p.radius * p.radius;
  bool found = false;
  const double a = d.x() * d.x() + d.y() * d.y();
  const double c = ox * ox + oy * oy - r2;
  if (a > 1e-18 && c > 0) {
    const double b = ox * d.x() + oy * d.y();
    const double disc = b * b - a * c;
    if (disc >= 0 && b < 0) {
      const double ts = (-b - std::sqrt(disc)) / a;
      const double z = o.z() + ts * d.z();
      if (ts > kMinT && ts < t_max && z >= p.lo.z() && z <= p.hi.z()) {
        *t = ts;
        *face = 0;
        t_max = ts;
        found = true;
      }
    }
  }
  // Top cap.
  if (d.z() < 0 && o.z() > p.hi.z()) {
    const double tc = (p.hi.z() - o.z()) / d.z();
    if (tc > kMinT && tc < t_max) {
      const double x = ox + tc * d.x(), y = oy + tc * d.y();
      if (x * x + y * y <= r2) {
        *t = tc;
        *face = 1;
        found = true;
      }
    }
  }
  return found;
}

inline bool HitSphere(const Primitive& p, const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                      double t_max, double* t) {
  const Eigen::Vector3d oc = o - p.center;
  const double b = oc.dot(d);
  const double c = oc.squaredNorm() - p.radius * p.radius;
  if (c <= 0 || b >= 0) return false;  // inside, or moving away
  const double disc = b * b - c;
  if (disc < 0) return false;
  const double ts = -b - std::sqrt(disc);
  if (ts <= kMinT || ts >= t_max) return false;
  *t = ts;
  return true;
}

}  // namespace

void Scene::BuildIndex(double cell_size) {
  LIMNER_CHECK(!prims.empty(), "synth scene has no primitives");
  LIMNER_CHECK(prims.size() < (1u << 31), "synth scene too large");
  bounds_lo = prims[0].lo;
  bounds_hi = prims[0].hi;
  for (const Primitive& p : prims) {
    bounds_lo = bounds_lo.cwiseMin(p.lo);
    bounds_hi = bounds_hi.cwiseMax(p.hi);
  }
  bounds_lo.z() = std::min(bounds_lo.z(), 0.0);
  cell_ = cell_size;
  nx_ = std::max(1, static_cast<int>(std::ceil((bounds_hi.x() - bounds_lo.x()) / cell_)));
  ny_ = std::max(1, static_cast<int>(std::ceil((bounds_hi.y() - bounds_lo.y()) / cell_)));
  std::vector<std::vector<uint32_t>> lists(static_cast<size_t>(nx_) * ny_);
  auto cell_of = [&](double v, double lo, int n) {
    return std::clamp(static_cast<int>(std::floor((v - lo) / cell_)), 0, n - 1);
  };
  for (size_t i = 0; i < prims.size(); ++i) {
    const Primitive& p = prims[i];
    const int x0 = cell_of(p.lo.x(), bounds_lo.x(), nx_),
              x1 = cell_of(p.hi.x(), bounds_lo.x(), nx_);
    const int y0 = cell_of(p.lo.y(), bounds_lo.y(), ny_),
              y1 = cell_of(p.hi.y(), bounds_lo.y(), ny_);
    for (int iy = y0; iy <= y1; ++iy)
      for (int ix = x0; ix <= x1; ++ix)
        lists[static_cast<size_t>(iy) * nx_ + ix].push_back(static_cast<uint32_t>(i));
  }
  cell_begin_.assign(lists.size() + 1, 0);
  cell_items_.clear();
  for (size_t c = 0; c < lists.size(); ++c) {
    cell_begin_[c] = static_cast<uint32_t>(cell_items_.size());
    cell_items_.insert(cell_items_.end(), lists[c].begin(), lists[c].end());
  }
  cell_begin_[lists.size()] = static_cast<uint32_t>(cell_items_.size());
}

template <bool kAnyHit>
bool Scene::Trace(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double t_max,
                  Hit* hit) const {
  double best = t_max;
  int best_prim = -2, best_face = 0;
  if (d.z() < 0 && o.z() > 0) {
    const double tg = -o.z() / d.z();
    if (tg > kMinT && tg < best) {
      if (kAnyHit) return true;
      best = tg;
      best_prim = -1;
    }
  }
  Eigen::Vector3d inv;
  for (int a = 0; a < 3; ++a) inv[a] = 1.0 / (std::abs(d[a]) > 1e-30 ? d[a] : 1e-30);

  // Clip against the primitives' bounds.
  double t0 = 0, t1 = best;
  for (int a = 0; a < 3; ++a) {
    double ta = (bounds_lo[a] - o[a]) * inv[a];
    double tb = (bounds_hi[a] - o[a]) * inv[a];
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta);
    t1 = std::min(t1, tb);
  }
  if (t0 < t1) {
    const double px = o.x() + t0 * d.x() - bounds_lo.x(), py = o.y() + t0 * d.y() - bounds_lo.y();
    int ix = std::clamp(static_cast<int>(std::floor(px / cell_)), 0, nx_ - 1);
    int iy = std::clamp(static_cast<int>(std::floor(py / cell_)), 0, ny_ - 1);
    const int sx = d.x() > 0 ? 1 : -1, sy = d.y() > 0 ? 1 : -1;
    constexpr double kInf = std::numeric_limits<double>::infinity();
    const bool move_x = std::abs(d.x()) > 1e-12, move_y = std::abs(d.y()) > 1e-12;
    double tx = move_x ? (bounds_lo.x() + (ix + (sx > 0)) * cell_ - o.x()) * inv.x() : kInf;
    double ty = move_y ? (bounds_lo.y() + (iy + (sy > 0)) * cell_ - o.y()) * inv.y() : kInf;
    const double dtx = move_x ? cell_ * std::abs(inv.x()) : kInf;
    const double dty = move_y ? cell_ * std::abs(inv.y()) : kInf;
    for (;;) {
      const size_t c = static_cast<size_t>(iy) * nx_ + ix;
      for (uint32_t k = cell_begin_[c]; k < cell_begin_[c + 1]; ++k) {
        const uint32_t idx = cell_items_[k];
        const Primitive& p = prims[idx];
        // Primitives entirely behind the origin along z cannot be hit.
        if (d.z() >= 0 ? p.hi.z() < o.z() : p.lo.z() > o.z()) continue;
        double t;
        int face = 0;
        bool found;
        switch (p.shape) {
          case Shape::kBox:
            found = HitBox(p, o, inv, best, &t, &face);
            break;
          case Shape::kCylinder:
            found = HitCylinder(p, o, d, best, &t, &face);
            break;
          default:
            found = HitSphere(p, o, d, best, &t);
            break;
        }
        if (found) {
          if (kAnyHit) return true;
          best = t;
          best_prim = static_cast<int>(idx);
          best_face = face;
        }
      }
      const double t_exit = std::min(tx, ty);
      if (t_exit >= best || t_exit >= t1) break;
      if (tx < ty) {
        ix += sx;
        if (ix < 0 || ix >= nx_) break;
        tx += dtx;
      } else {
        iy += sy;
        if (iy < 0 || iy >= ny_) break;
        ty += dty;
      }
    }
  }
  if (best_prim == -2) return false;
  if (kAnyHit) return true;
  hit->t = best;
  hit->prim = best_prim;
  hit->face = best_face;
  hit->point = o + best * d;
  if (best_prim < 0) {
    hit->normal = Eigen::Vector3d::UnitZ();
    hit->point.z() = 0;
    return true;
  }
  const Primitive& p = prims[best_prim];
  switch (p.shape) {
    case Shape::kBox:
      hit->normal = Eigen::Vector3d::Zero();
      hit->normal[best_face / 2] = (best_face & 1) ? 1.0 : -1.0;
      break;
    case Shape::kCylinder:
      if (best_face == 1) {
        hit->normal = Eigen::Vector3d::UnitZ();
      } else {
        hit->normal =
            Eigen::Vector3d(hit->point.x() - p.center.x(), hit->point.y() - p.center.y(), 0)
                .normalized();
      }
      break;
    default:
      hit->normal = (hit->point - p.center) / p.radius;
      break;
  }
  return true;
}

bool Scene::Intersect(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, double t_max,
                      Hit* hit) const {
  return Trace<false>(origin, dir, t_max, hit);
}

bool Scene::Occluded(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir,
                     double t_max) const {
  return Trace<true>(origin, dir, t_max, nullptr);
}

}  // namespace limner::synth
