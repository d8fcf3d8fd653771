// Blocked projection of scene points for the alignment's z-buffers
// (ExtractLidarEdges, CollectNidSamples): both project every scene point at
// every call, which made Camera::Project's scalar, branchy float path a
// large part of an alignment. The block loop below does the same float
// operations in the same order as Camera::Project<float> (so every kept
// point gets bit-identical u, v, z) but without branches, so GCC
// vectorizes it; the equidistant lens (atan) keeps the scalar path.
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <vector>

#include "engine/core/camera.h"
#include "engine/core/deinterleave.h"

namespace limner {
namespace align_internal {

constexpr size_t kProjectBlock = 256;

struct ProjectedPoints {
  alignas(32) float u[kProjectBlock], v[kProjectBlock], z[kProjectBlock];
  alignas(32) int keep[kProjectBlock];  // in front, inside the lens radius and the box
};

// keep ? a : b for keep 0 or 1, as bit operations: GCC does not if-convert
// the ?: of a value that feeds a division, which keeps the loop scalar.
inline float Select(int keep, float a, float b) {
  uint32_t x, y;
  std::memcpy(&x, &a, 4);
  std::memcpy(&y, &b, 4);
  const uint32_t m = 0u - static_cast<uint32_t>(keep);
  x = (x & m) | (y & ~m);
  std::memcpy(&a, &x, 4);
  return a;
}

// Projects points through p_camera = R p + t, summed as Eigen sums
// `R * p + t` for a Matrix3f (r0 x + (r1 y + r2 z), then + t: another order
// changes the last bit of a third of the points), and the camera; keep[j] says whether
// Camera::Project<float> succeeds and lo_u <= u <= hi_u, lo_v <= v <= hi_v.
// u, v, z are exact for kept points and meaningless otherwise.
class BlockProjector {
 public:
  BlockProjector(const Camera& camera, const Eigen::Matrix3f& R, const Eigen::Vector3f& t,
                 float lo_u, float lo_v, float hi_u, float hi_v)
      : camera_(camera), lo_u_(lo_u), lo_v_(lo_v), hi_u_(hi_u), hi_v_(hi_v) {
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) R_[3 * r + c] = R(r, c);
    for (int k = 0; k < 3; ++k) t_[k] = t[k];
    // The same float conversions of the double fields as Project<float>.
    for (int k = 0; k < 8; ++k) d_[k] = static_cast<float>(camera.dist[k]);
    fx_ = static_cast<float>(camera.fx), fy_ = static_cast<float>(camera.fy);
    cx_ = static_cast<float>(camera.cx), cy_ = static_cast<float>(camera.cy);
    max_r2_ = static_cast<float>(camera.max_r2);
    scalar_ = camera.model == DistortionModel::kEquidistant;
  }

  // Points [base, base + n) of `positions`, n <= kProjectBlock.
  void Project(const std::vector<Eigen::Vector3f>& positions, size_t base, size_t n,
               ProjectedPoints* out) const {
    const float r00 = R_[0], r01 = R_[1], r02 = R_[2], r10 = R_[3], r11 = R_[4], r12 = R_[5],
                r20 = R_[6], r21 = R_[7], r22 = R_[8];
    const float tx = t_[0], ty = t_[1], tz = t_[2];
    const float lo_u = lo_u_, lo_v = lo_v_, hi_u = hi_u_, hi_v = hi_v_;
    if (scalar_) {
      for (size_t j = 0; j < n; ++j) {
        const Eigen::Vector3f& p = positions[base + j];
        const float pc[3] = {r00 * p.x() + (r01 * p.y() + r02 * p.z()) + tx,
                             r10 * p.x() + (r11 * p.y() + r12 * p.z()) + ty,
                             r20 * p.x() + (r21 * p.y() + r22 * p.z()) + tz};
        float uv[2];
        const bool ok = camera_.Project(pc, uv);
        out->u[j] = ok ? uv[0] : 0.0f;
        out->v[j] = ok ? uv[1] : 0.0f;
        out->z[j] = pc[2];
        out->keep[j] = ok && uv[0] >= lo_u && uv[1] >= lo_v && uv[0] <= hi_u && uv[1] <= hi_v;
      }
      return;
    }
    alignas(32) float px[kProjectBlock], py[kProjectBlock], pz[kProjectBlock];
    DeinterleaveXyz(positions[base].data(), n, px, py, pz);
    // Plain locals: nothing in the loop the vectorizer sees as control flow.
    const float k1 = d_[0], k2 = d_[1], p1 = d_[2], p2 = d_[3], k3 = d_[4], k4 = d_[5], k5 = d_[6],
                k6 = d_[7];
    const float fx = fx_, fy = fy_, cx = cx_, cy = cy_, max_r2 = max_r2_;
    float* ou = out->u;
    float* ov = out->v;
    float* oz = out->z;
    int* ok = out->keep;
    for (size_t j = 0; j < n; ++j) {
      const float X = px[j], Y = py[j], Z = pz[j];
      const float xc = r00 * X + (r01 * Y + r02 * Z) + tx;
      const float yc = r10 * X + (r11 * Y + r12 * Z) + ty;
      const float zc = r20 * X + (r21 * Y + r22 * Z) + tz;
      const int front = zc > 1e-6f;
      const float zs = Select(front, zc, 1.0f);  // behind: any finite value
      const float x = xc / zs, y = yc / zs;
      const float r2 = x * x + y * y;
      const int inside = r2 < max_r2;
      // DistortNormalized's expression, term by term.
      const float r4 = r2 * r2;
      const float r6 = r4 * r2;
      const float num = 1.0f + k1 * r2 + k2 * r4 + k3 * r6;
      const float den = 1.0f + k4 * r2 + k5 * r4 + k6 * r6;
      const float radial = num / den;
      const float xd = x * radial + 2.0f * p1 * x * y + p2 * (r2 + 2.0f * x * x);
      const float yd = y * radial + p1 * (r2 + 2.0f * y * y) + 2.0f * p2 * x * y;
      const float u = fx * xd + cx;
      const float v = fy * yd + cy;
      ou[j] = u;
      ov[j] = v;
      oz[j] = zc;
      ok[j] = front & inside & int(u >= lo_u) & int(v >= lo_v) & int(u <= hi_u) & int(v <= hi_v);
    }
  }

 private:
  const Camera& camera_;
  float R_[9], t_[3], d_[8];
  float fx_, fy_, cx_, cy_, max_r2_;
  float lo_u_, lo_v_, hi_u_, hi_v_;
  bool scalar_;
};

}  // namespace align_internal
}  // namespace limner
