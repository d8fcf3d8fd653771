#include "engine/color/image_colorizer.h"

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstring>

#include "engine/core/check.h"
#include "engine/core/deinterleave.h"

namespace limner {
namespace {

static_assert(offsetof(Candidate, rgb) == offsetof(Candidate, flags) + 1,
              "ColorizeImage stores flags and rgb as one 4-byte word");

// acos to ~1e-4 rad (Abramowitz & Stegun 4.4.45); libm's is several times
// slower and the score needs nowhere near full precision.
inline float FastAcos(float x) {
  const float ax = std::fabs(x);
  float r = ((-0.0187293f * ax + 0.0742610f) * ax - 0.2121144f) * ax + 1.5707288f;
  r *= std::sqrt(1.0f - ax);
  // x >= 0 ? r : pi - r, spelled as selects of constants and a negation
  // (bit-identical) so the loop calling it vectorizes: GCC will not
  // if-convert a subtraction that may trap.
  const bool positive = x >= 0;
  return (positive ? 0.0f : 3.14159265f) + (positive ? r : -r);
}

// Bilinear sampling in 8.8 fixed point: the same colors as float weights to
// within one level, without twelve int-to-float conversions per sample.
// SSE2 (the x86-64 baseline) does the three channels and both rows at once,
// with exactly the integer arithmetic of
//   top = a[c] * (256 - ax) + a[c + 3] * ax   (likewise bottom from b)
//   rgb[2 - c] = (top * (256 - ay) + bottom * ay + 32768) >> 16,
// a third of the instructions of the scalar form, which was the largest
// part of the per-candidate work. Returns R | G << 8 | B << 16.
inline uint32_t SampleRgbFixedPoint(const ImageView& image, float u, float v) {
  int x0 = static_cast<int>(u), y0 = static_cast<int>(v);
  if (x0 >= image.width - 1) x0 = image.width - 2;
  if (y0 >= image.height - 1) y0 = image.height - 2;
  const int ax = static_cast<int>((u - x0) * 256.0f + 0.5f);
  const int ay = static_cast<int>((v - y0) * 256.0f + 0.5f);
  const uint8_t* a = image.data + y0 * image.step + x0 * 3;
  const uint8_t* b = a + image.step;
  const __m128i zero = _mm_setzero_si128();
  // Two neighbouring BGR pixels (6 bytes) per 8-byte load. The top row's two
  // extra bytes lie in the next row; the bottom row is loaded from two bytes
  // earlier (still inside the image: it is not the first row) and shifted,
  // so nothing is read past the last pixel.
  const __m128i top_px =
      _mm_unpacklo_epi8(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(a)), zero);
  const __m128i bottom_px = _mm_unpacklo_epi8(
      _mm_srli_epi64(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(b - 2)), 16), zero);
  // 16-bit lanes: pixel x0's B, G, R then pixel x0+1's, weighted by
  // (256 - ax) x3, ax x3 (masked broadcasts: cheaper than _mm_set_epi16).
  // Every product and the sums stay below 256 * 256, exact in unsigned 16 bits.
  const __m128i wx = _mm_or_si128(_mm_and_si128(_mm_set1_epi16(static_cast<int16_t>(256 - ax)),
                                                _mm_set_epi16(0, 0, 0, 0, 0, -1, -1, -1)),
                                  _mm_and_si128(_mm_set1_epi16(static_cast<int16_t>(ax)),
                                                _mm_set_epi16(0, 0, -1, -1, -1, 0, 0, 0)));
  __m128i top = _mm_mullo_epi16(top_px, wx);
  top = _mm_add_epi16(top, _mm_srli_si128(top, 6));
  __m128i bottom = _mm_mullo_epi16(bottom_px, wx);
  bottom = _mm_add_epi16(bottom, _mm_srli_si128(bottom, 6));
  // Lanes 0-2 top, 4-6 bottom; the products need 32 bits: low and high halves.
  const __m128i rows = _mm_unpacklo_epi64(top, bottom);
  const __m128i wy = _mm_unpacklo_epi64(_mm_set1_epi16(static_cast<int16_t>(256 - ay)),
                                        _mm_set1_epi16(static_cast<int16_t>(ay)));
  const __m128i lo = _mm_mullo_epi16(rows, wy), hi = _mm_mulhi_epu16(rows, wy);
  const __m128i sum = _mm_add_epi32(
      _mm_add_epi32(_mm_unpacklo_epi16(lo, hi), _mm_unpackhi_epi16(lo, hi)), _mm_set1_epi32(32768));
  // Results fit a byte; BGR -> RGB by swapping 16-bit lanes 0 and 2.
  __m128i px = _mm_packs_epi32(_mm_srli_epi32(sum, 16), zero);
  px = _mm_shufflelo_epi16(px, _MM_SHUFFLE(3, 0, 1, 2));
  return static_cast<uint32_t>(_mm_cvtsi128_si32(_mm_packus_epi16(px, zero))) & 0xffffffu;
}

// keep ? x : 0 for keep 0 or 1, as bit operations: GCC sinks the
// computation of an operand used only in one arm of ?: into a branch, which
// then keeps the loop from vectorizing.
inline float ZeroUnless(int keep, float x) {
  uint32_t bits;
  std::memcpy(&bits, &x, 4);
  bits &= 0u - static_cast<uint32_t>(keep);
  std::memcpy(&x, &bits, 4);
  return x;
}

// Projected values of up to kBlock consecutive scene points. `keep` says
// whether the point is in front of the camera and inside the image. For a
// point not kept u, v and splat_px are 0 (so that loops over whole blocks
// may convert them to cells: converting garbage to int is undefined) and
// the other values are meaningless.
constexpr size_t kBlock = 256;
struct ProjectedBlock {
  alignas(32) float u[kBlock], v[kBlock], z[kBlock], splat_px[kBlock];
  alignas(32) float range[kBlock], cos_incidence[kBlock];
  alignas(32) int keep[kBlock];
};

// What both projectors need of a view, in the scene's float frame.
struct SceneView {
  Eigen::Matrix3f R;       // camera_from_world rotation
  Eigen::Vector3f t;       // camera_from_world applied to the scene origin
  Eigen::Vector3f centre;  // camera centre: range and incidence need no rotation
  float max_u, max_v, splat_k;
  SceneView(const Scene& scene, const Camera& camera, const Rigid3d& world_from_camera,
            const VisibilityOptions& options) {
    const Rigid3d camera_from_world = world_from_camera.Inverse();
    R = camera_from_world.rotation.toRotationMatrix().cast<float>();
    t = (camera_from_world * scene.origin).cast<float>();
    centre = (world_from_camera.translation - scene.origin).cast<float>();
    max_u = camera.width - 1, max_v = camera.height - 1;
    splat_k = options.splat_scale * static_cast<float>(0.5 * (camera.fx + camera.fy));
  }
};

// Plumb_bob and rational_polynomial lenses, the hot loop of every scene job:
// blocks of points go through branch-free float loops the compiler
// vectorizes (the generic templated Camera::Project is scalar double and
// cannot skip the rational denominator when it is 1).
template <bool kRational>
class PolynomialProjector {
 public:
  PolynomialProjector(const Scene& scene, const Camera& camera, const Rigid3d& world_from_camera,
                      const VisibilityOptions& options)
      : fx_(camera.fx),
        fy_(camera.fy),
        cx_(camera.cx),
        cy_(camera.cy),
        k1_(camera.dist[0]),
        k2_(camera.dist[1]),
        p1_(camera.dist[2]),
        p2_(camera.dist[3]),
        k3_(camera.dist[4]),
        k4_(camera.dist[5]),
        k5_(camera.dist[6]),
        k6_(camera.dist[7]),
        max_r2_(static_cast<float>(std::min(camera.max_r2, 1e30))),
        positions_(scene.positions.data()->data()),
        normals_(scene.normals.data()->data()),
        spacing_(scene.spacing.data()) {
    const SceneView view(scene, camera, world_from_camera, options);
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) R_[3 * r + c] = view.R(r, c);
    for (int k = 0; k < 3; ++k) t_[k] = view.t[k], centre_[k] = view.centre[k];
    max_u_ = view.max_u, max_v_ = view.max_v, splat_k_ = view.splat_k;
  }

  // Scene points [base, base + nb), nb <= kBlock.
  void Project(size_t base, size_t nb, ProjectedBlock* b) const {
    // Plain locals: the loop body must be free of anything the vectorizer
    // sees as control flow (Eigen accessors, std::min's references).
    const float fx = fx_, fy = fy_, cx = cx_, cy = cy_;
    const float k1 = k1_, k2 = k2_, p1 = p1_, p2 = p2_, k3 = k3_, k4 = k4_, k5 = k5_, k6 = k6_;
    const float max_r2 = max_r2_, max_u = max_u_, max_v = max_v_, splat_k = splat_k_;
    const float r00 = R_[0], r01 = R_[1], r02 = R_[2], r10 = R_[3], r11 = R_[4], r12 = R_[5],
                r20 = R_[6], r21 = R_[7], r22 = R_[8];
    const float tx = t_[0], ty = t_[1], tz = t_[2];
    const float ccx = centre_[0], ccy = centre_[1], ccz = centre_[2];
    const float* p = positions_ + 3 * base;
    const float* q = normals_ + 3 * base;
    const float* s = spacing_ + base;
    // Deinterleave first: with the stride-3 loads inside the math loop GCC
    // vectorizes it only two floats wide.
    alignas(32) float px[kBlock], py[kBlock], pz[kBlock], nx[kBlock], ny[kBlock], nz[kBlock];
    DeinterleaveXyz(p, nb, px, py, pz);
    DeinterleaveXyz(q, nb, nx, ny, nz);
    for (size_t j = 0; j < nb; ++j) {
      const float X = px[j], Y = py[j], Z = pz[j];
      const float xc = r00 * X + r01 * Y + r02 * Z + tx;
      const float yc = r10 * X + r11 * Y + r12 * Z + ty;
      const float zc = r20 * X + r21 * Y + r22 * Z + tz;
      const float iz = 1.0f / zc;
      const float x = xc * iz, y = yc * iz;
      const float r2 = x * x + y * y;
      float radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3));
      if (kRational) radial /= 1 + r2 * (k4 + r2 * (k5 + r2 * k6));
      const float xy2 = 2 * x * y;
      const float u = fx * (x * radial + p1 * xy2 + p2 * (r2 + 2 * x * x)) + cx;
      const float v = fy * (y * radial + p1 * (r2 + 2 * y * y) + p2 * xy2) + cy;
      // NaN (behind or at the camera) fails every comparison.
      const int keep =
          (zc > 1e-6f) & (r2 < max_r2) & (u >= 0) & (v >= 0) & (u <= max_u) & (v <= max_v);
      const float splat = splat_k * s[j] * iz;
      b->keep[j] = keep;
      b->u[j] = ZeroUnless(keep, u), b->v[j] = ZeroUnless(keep, v), b->z[j] = zc;
      b->splat_px[j] = ZeroUnless(keep, splat);
      const float rx = X - ccx, ry = Y - ccy, rz = Z - ccz;
      const float range = std::sqrt(rx * rx + ry * ry + rz * rz);
      // An undetermined (zero) normal counts as grazing.
      const float dot = std::fabs(nx[j] * rx + ny[j] * ry + nz[j] * rz);
      b->range[j] = range;
      const float cos_inc = dot / (range > 1e-6f ? range : 1e-6f);
      b->cos_incidence[j] = cos_inc < 1.0f ? cos_inc : 1.0f;
    }
  }

 private:
  float fx_, fy_, cx_, cy_, k1_, k2_, p1_, p2_, k3_, k4_, k5_, k6_, max_r2_;
  float R_[9], t_[3], centre_[3], max_u_, max_v_, splat_k_;
  const float* positions_;
  const float* normals_;
  const float* spacing_;
};

// Any other lens model, through the reference Camera::Project, one point at
// a time.
class GenericProjector {
 public:
  GenericProjector(const Scene& scene, const Camera& camera, const Rigid3d& world_from_camera,
                   const VisibilityOptions& options)
      : scene_(scene), camera_(camera), view_(scene, camera, world_from_camera, options) {}

  void Project(size_t base, size_t nb, ProjectedBlock* b) const {
    const Eigen::Matrix3f& R = view_.R;
    const Eigen::Vector3f &t = view_.t, &centre = view_.centre;
    for (size_t j = 0; j < nb; ++j) {
      const size_t i = base + j;
      const Eigen::Vector3f& position = scene_.positions[i];
      const Eigen::Vector3f pc = R * position + t;
      float uv[2];
      const bool keep = camera_.Project(pc.data(), uv) && uv[0] >= 0 && uv[1] >= 0 &&
                        uv[0] <= view_.max_u && uv[1] <= view_.max_v;
      b->keep[j] = keep;
      if (!keep) {
        b->u[j] = b->v[j] = b->z[j] = b->splat_px[j] = 0;  // uv may be unset
        continue;
      }
      b->u[j] = uv[0], b->v[j] = uv[1], b->z[j] = pc.z();
      b->splat_px[j] = view_.splat_k * scene_.spacing[i] / pc.z();
      const Eigen::Vector3f ray = position - centre;
      const float range = ray.norm();
      b->range[j] = range;
      // An undetermined (zero) normal counts as grazing.
      b->cos_incidence[j] =
          std::min(1.0f, std::fabs(scene_.normals[i].dot(ray)) / std::max(range, 1e-6f));
    }
  }

 private:
  const Scene& scene_;
  const Camera& camera_;
  const SceneView view_;
};

// Calls f(projector) with the projector for the camera's lens model.
template <typename F>
void WithProjector(const Scene& scene, const Camera& camera, const Rigid3d& world_from_camera,
                   const VisibilityOptions& options, F&& f) {
  if (camera.model == DistortionModel::kEquidistant) {
    f(GenericProjector(scene, camera, world_from_camera, options));
  } else if (camera.dist[5] != 0 || camera.dist[6] != 0 || camera.dist[7] != 0) {
    f(PolynomialProjector<true>(scene, camera, world_from_camera, options));
  } else {
    f(PolynomialProjector<false>(scene, camera, world_from_camera, options));
  }
}

// Splats the kept points of a block. Cells and radii are computed in a loop
// the compiler vectorizes, as DepthBuffer::SplatPoint would.
void SplatBlock(const ProjectedBlock& b, size_t nb, DepthBuffer* zbuf) {
  alignas(32) int cell_x[kBlock], cell_y[kBlock], radius[kBlock];
  const float inv_cell = zbuf->inv_cell();
  const int max_r = zbuf->max_splat_cells();
  for (size_t j = 0; j < nb; ++j) {
    cell_x[j] = static_cast<int>(b.u[j] * inv_cell);
    cell_y[j] = static_cast<int>(b.v[j] * inv_cell);
    const int r = static_cast<int>(b.splat_px[j] * inv_cell);
    radius[j] = r < max_r ? r : max_r;
  }
  for (size_t j = 0; j < nb; ++j) {
    if (b.keep[j]) zbuf->SplatCells(cell_x[j], cell_y[j], radius[j], b.z[j]);
  }
}

}  // namespace

void ProjectScene(const Scene& scene, const Camera& camera, const Rigid3d& world_from_camera,
                  const VisibilityOptions& options, ProjectedPoints* out, DepthBuffer* splat_into) {
  const size_t n = scene.size();
  // Sized once and trimmed at the end: push_back's checks cost more than the math.
  out->u.resize(n), out->v.resize(n), out->z.resize(n), out->splat_px.resize(n);
  out->range.resize(n), out->cos_incidence.resize(n), out->scene_index.resize(n);
  size_t m = 0;
  WithProjector(scene, camera, world_from_camera, options, [&](const auto& projector) {
    float *const ou = out->u.data(), *const ov = out->v.data(), *const oz = out->z.data();
    float *const os = out->splat_px.data(), *const orange = out->range.data();
    float* const ocos = out->cos_incidence.data();
    uint32_t* const oindex = out->scene_index.data();
    ProjectedBlock b;
    for (size_t base = 0; base < n; base += kBlock) {
      const size_t nb = std::min(kBlock, n - base);
      projector.Project(base, nb, &b);
      // Branch-free compaction: every point is written at the next free
      // slot (the arrays hold n, and m <= base + j), only kept ones advance
      // it; the keep pattern at the image border would mispredict a branch.
      for (size_t j = 0; j < nb; ++j) {
        ou[m] = b.u[j], ov[m] = b.v[j], oz[m] = b.z[j], os[m] = b.splat_px[j];
        orange[m] = b.range[j], ocos[m] = b.cos_incidence[j];
        oindex[m] = static_cast<uint32_t>(base + j);
        m += b.keep[j];
      }
      if (splat_into) SplatBlock(b, nb, splat_into);
    }
  });
  out->u.resize(m), out->v.resize(m), out->z.resize(m), out->splat_px.resize(m);
  out->range.resize(m), out->cos_incidence.resize(m), out->scene_index.resize(m);
}

void ColorizeImage(const Scene& scene, const Camera& camera, const Rigid3d& world_from_camera,
                   const ImageView& image, uint16_t image_index, float reprojection_px,
                   const ImageColorizerOptions& options, CandidateList* out,
                   ImageColorizeStats* stats) {
  LIMNER_CHECK(image.width == camera.width && image.height == camera.height,
               "image is " << image.width << "x" << image.height << " but camera '" << camera.name
                           << "' is " << camera.width << "x" << camera.height);
  const VisibilityOptions& vis = options.visibility;
  // Reused per thread: a scene job runs image after image on the same worker.
  // (Projecting twice, once for the z-buffer and once to color, instead of
  // keeping these arrays measured slower: the second projection costs more
  // than rereading them.)
  thread_local ProjectedPoints pts;
  thread_local DepthBuffer zbuf;
  zbuf.Reset(camera.width, camera.height, vis);
  ProjectScene(scene, camera, world_from_camera, vis, &pts, &zbuf);
  zbuf.ComputeEdgeMask();

  const float border = vis.border_px;
  const float max_u = camera.width - 1 - border, max_v = camera.height - 1 - border;
  const float f_mean = static_cast<float>(0.5 * (camera.fx + camera.fy));
  const float cell_px = static_cast<float>(vis.cell_px);
  const float tol_m = vis.depth_tolerance_m, tol_rel = vis.depth_tolerance_rel;
  const float inv_cell = zbuf.inv_cell();
  const int cols = zbuf.cols();
  constexpr float kDegPerRad = static_cast<float>(180.0 / M_PI);
  const size_t np = pts.size();
  const size_t first = out->size();
  out->resize(first + np);
  // Plain pointers: the byte stores of the candidates may alias anything, so
  // members read through references would be reloaded after each one.
  Candidate* const dst = out->data() + first;
  const float *const pu = pts.u.data(), *const pv = pts.v.data(), *const pz = pts.z.data();
  const float *const psplat = pts.splat_px.data(), *const prange = pts.range.data();
  const float* const pcos = pts.cos_incidence.data();
  const uint32_t* const pindex = pts.scene_index.data();
  const uint32_t* const point_ids = scene.point_ids.data();
  const float* const depth = zbuf.depth_data();
  const uint8_t* const edge = zbuf.edge_data();
  size_t written = 0, at_edge = 0, near_border = 0;
  // Blocks: the per-point arithmetic that does not depend on visibility
  // (cell, tolerance, incidence angle, border flag) runs in a loop the
  // compiler vectorizes; the second loop keeps only the gathers, the test
  // and the sampling.
  alignas(32) int cell_of[kBlock];
  alignas(32) float tol_of[kBlock], deg_of[kBlock];
  alignas(32) uint8_t border_of[kBlock];
  for (size_t base = 0; base < np; base += kBlock) {
    const size_t nb = std::min(kBlock, np - base);
    const float *const u = pu + base, *const v = pv + base, *const z = pz + base;
    const float* const cos_inc = pcos + base;
    for (size_t j = 0; j < nb; ++j) {
      // As DepthBuffer::cell_of.
      cell_of[j] = static_cast<int>(v[j] * inv_cell) * cols + static_cast<int>(u[j] * inv_cell);
      tol_of[j] = tol_m + tol_rel * z[j];
      deg_of[j] = FastAcos(cos_inc[j]) * kDegPerRad;
      border_of[j] = (u[j] < border) | (v[j] < border) | (u[j] > max_u) | (v[j] > max_v);
    }
    for (size_t j = 0; j < nb; ++j) {
      const int cell = cell_of[j];
      const float zj = z[j], base_tol = tol_of[j];
      const float nearest = depth[cell];
      if (zj > nearest + base_tol) {
        // On a slanted surface one cell spans a range of depths, and the flat
        // splats of neighbours sit nearer still: widen the tolerance by the
        // depth change across (splat radius + cell) at this incidence before
        // calling the point hidden. Far, grazing ground needs the wide cap.
        const float c = cos_inc[j];
        const float tan_inc =
            std::min(20.0f, std::sqrt(std::max(0.0f, 1 - c * c)) / std::max(c, 1e-3f));
        const float slope_term = tan_inc * (psplat[base + j] + cell_px) * zj / f_mean;
        if (zj > nearest + base_tol + slope_term) continue;
      }
      const uint32_t at_depth_edge = edge[cell];
      const uint32_t at_border = border_of[j];
      at_edge += at_depth_edge;
      near_border += at_border;
      const uint32_t flags =
          at_depth_edge * kCandidateAtDepthEdge | at_border * kCandidateNearBorder;
      // flags and rgb are adjacent bytes: one 4-byte store.
      const uint32_t flags_rgb = flags | SampleRgbFixedPoint(image, u[j], v[j]) << 8;
      Candidate& c = dst[written++];
      c.point = point_ids[pindex[base + j]];
      c.image = image_index;
      std::memcpy(&c.flags, &flags_rgb, 4);
      c.u = u[j];
      c.v = v[j];
      c.incidence_deg = deg_of[j];
      c.range_m = prange[base + j];
      c.reprojection_px = reprojection_px;
      c.score = 0;
    }
  }
  out->resize(first + written);
  ImageColorizeStats s;
  s.scene_points = scene.size();
  s.projected = np;
  s.occluded = np - written;
  s.at_edge = at_edge;
  s.near_border = near_border;
  s.candidates = written;
  if (stats) *stats = s;
}

}  // namespace limner
