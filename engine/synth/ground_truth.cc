#include "engine/synth/ground_truth.h"

#include <cstring>
#include <sstream>

#include "engine/core/check.h"

static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__, "colors.ply is written little-endian");

namespace limner::synth {

VisibilityCounter::VisibilityCounter(const Scene& scene, const Camera& camera,
                                     const std::vector<Rigid3d>& world_from_camera,
                                     double tolerance_m)
    : scene_(scene), camera_(camera), tolerance_(tolerance_m) {
  for (const Rigid3d& pose : world_from_camera) {
    View v;
    v.camera_from_world = pose.rotation.conjugate().toRotationMatrix();
    v.centre = pose.translation;
    views_.push_back(v);
  }
}

uint8_t VisibilityCounter::Count(const Eigen::Vector3d& p) const {
  int count = 0;
  for (const View& v : views_) {
    const Eigen::Vector3d d = p - v.centre;
    const Eigen::Vector3d pc = v.camera_from_world * d;
    if (pc.z() <= 0.05) continue;
    Eigen::Vector2d uv;
    if (!camera_.Project(pc, &uv) || !camera_.InImage(uv)) continue;
    const double dist = d.norm();
    if (dist <= tolerance_) continue;
    if (scene_.Occluded(v.centre, d / dist, dist - tolerance_)) continue;
    if (++count == 254) break;
  }
  return static_cast<uint8_t>(count);
}

ColorsPlyWriter::ColorsPlyWriter(const std::string& path, uint64_t rows)
    : path_(path), rows_(rows), file_(path) {
  std::ostringstream h;
  h << "ply\nformat binary_little_endian 1.0\n"
    << "comment limner synth ground truth: true albedo per map point, same order as map.ply\n"
    << "element vertex " << rows << "\n"
    << "property double x\nproperty double y\nproperty double z\n"
    << "property uchar red\nproperty uchar green\nproperty uchar blue\n"
    << "property uchar visible_images\nend_header\n";
  const std::string header = h.str();
  file_.stream().write(header.data(), static_cast<std::streamsize>(header.size()));
}

void ColorsPlyWriter::Append(const std::vector<Eigen::Vector3d>& positions,
                             const std::vector<Rgb>& rgb,
                             const std::vector<uint8_t>& visible_images) {
  LIMNER_CHECK(positions.size() == rgb.size() && rgb.size() == visible_images.size(),
               "colors.ply chunk arrays disagree");
  LIMNER_CHECK(written_ + positions.size() <= rows_,
               "colors.ply: more rows than announced (" << rows_ << ")");
  constexpr size_t kRow = 3 * sizeof(double) + 4;
  buffer_.resize(positions.size() * kRow);
  char* out = buffer_.data();
  for (size_t i = 0; i < positions.size(); ++i) {
    // x86-64 and every platform Limner targets are little-endian.
    std::memcpy(out, positions[i].data(), 3 * sizeof(double));
    out[24] = static_cast<char>(rgb[i][0]);
    out[25] = static_cast<char>(rgb[i][1]);
    out[26] = static_cast<char>(rgb[i][2]);
    out[27] = static_cast<char>(visible_images[i]);
    out += kRow;
  }
  file_.stream().write(buffer_.data(), static_cast<std::streamsize>(buffer_.size()));
  written_ += positions.size();
}

void ColorsPlyWriter::Commit() {
  LIMNER_CHECK(written_ == rows_,
               "colors.ply: " << written_ << " rows written, " << rows_ << " announced");
  file_.Commit();
}

}  // namespace limner::synth
