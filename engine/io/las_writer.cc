#include "engine/io/las_writer.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <vector>

#include "engine/core/check.h"
#include "engine/io/atomic_file.h"
#include "engine/io/ply_io.h"

namespace limner {
namespace {

constexpr double kScale = 0.001;
constexpr int kHeaderSize = 375;  // LAS 1.4
constexpr int kVlrHeaderSize = 54;
constexpr int kExtraBytesDescriptor = 192;
constexpr int kFormat7Size = 36;
constexpr int kExtraBytes = 12;  // source_index u32, image_id i32, score f32

// Little-endian packing into a byte buffer (LAS is little-endian).
class Packer {
 public:
  explicit Packer(std::vector<char>* out) : out_(out) {}
  template <typename T>
  void Put(T v) {
    char b[sizeof(T)];
    std::memcpy(b, &v, sizeof(T));
    out_->insert(out_->end(), b, b + sizeof(T));
  }
  void Text(const char* s, size_t width) {
    const size_t n = std::min(width, std::strlen(s));
    out_->insert(out_->end(), s, s + n);
    out_->insert(out_->end(), width - n, '\0');
  }
  void Zeros(size_t n) { out_->insert(out_->end(), n, '\0'); }

 private:
  std::vector<char>* out_;
};

// One Extra Bytes descriptor (LAS 1.4 R15, table 24).
void PutExtraBytes(Packer& p, uint8_t data_type, const char* name, const char* description) {
  p.Zeros(2);  // reserved
  p.Put<uint8_t>(data_type);
  p.Put<uint8_t>(0);  // options: no no_data, min, max, scale or offset
  p.Text(name, 32);
  p.Zeros(4);    // unused
  p.Zeros(120);  // no_data, min, max, scale, offset and the deprecated fields
  p.Text(description, 32);
}

Eigen::Vector3d LasOffset(const std::string& path, const Eigen::Vector3d& lo,
                          const Eigen::Vector3d& hi) {
  const Eigen::Vector3d offset = lo.array().floor();
  const double max_extent = (hi - offset).maxCoeff();
  LIMNER_CHECK(max_extent / kScale < std::numeric_limits<int32_t>::max(),
               path << ": the map spans " << max_extent
                    << " m, more than LAS 32-bit coordinates hold at 1 mm");
  return offset;
}

std::vector<char> LasPreamble(uint64_t n, const Eigen::Vector3d& offset, const Eigen::Vector3d& lo,
                              const Eigen::Vector3d& hi) {
  const uint32_t point_offset = kHeaderSize + kVlrHeaderSize + 3 * kExtraBytesDescriptor;
  std::vector<char> head;
  head.reserve(point_offset);  // also quiets GCC 12's -Wstringop-overflow false positive
  Packer h(&head);
  h.Text("LASF", 4);
  h.Put<uint16_t>(0);       // file source id
  h.Put<uint16_t>(1 << 4);  // global encoding: WKT CRS (required for formats 6-10)
  h.Zeros(16);              // project GUID
  h.Put<uint8_t>(1);
  h.Put<uint8_t>(4);
  h.Text("Limner", 32);
  h.Text("limner colored map", 32);
  h.Put<uint16_t>(1);  // creation day of year
  h.Put<uint16_t>(2026);
  h.Put<uint16_t>(kHeaderSize);
  h.Put<uint32_t>(point_offset);
  h.Put<uint32_t>(1);  // one VLR: the Extra Bytes descriptors
  h.Put<uint8_t>(7);
  h.Put<uint16_t>(kFormat7Size + kExtraBytes);
  h.Put<uint32_t>(0);  // legacy point count: 0 for formats > 5
  h.Zeros(20);         // legacy counts by return
  for (int k = 0; k < 3; ++k) h.Put<double>(kScale);
  for (int k = 0; k < 3; ++k) h.Put<double>(offset[k]);
  for (int k = 0; k < 3; ++k) {
    h.Put<double>(hi[k]);
    h.Put<double>(lo[k]);
  }
  h.Put<uint64_t>(0);  // waveform data
  h.Put<uint64_t>(0);  // first EVLR
  h.Put<uint32_t>(0);  // EVLR count
  h.Put<uint64_t>(n);
  h.Put<uint64_t>(n);  // every point is a first (single) return
  h.Zeros(14 * 8);
  LIMNER_CHECK(head.size() == kHeaderSize, "LAS header is " << head.size() << " bytes");
  h.Put<uint16_t>(0);  // VLR reserved
  h.Text("LASF_Spec", 16);
  h.Put<uint16_t>(4);  // Extra Bytes record
  h.Put<uint16_t>(3 * kExtraBytesDescriptor);
  h.Text("Limner provenance fields", 32);
  PutExtraBytes(h, 5, "source_index", "position in the uploaded map");
  PutExtraBytes(h, 6, "image_id", "report image index, -1 = none");
  PutExtraBytes(h, 9, "score", "reliability of the chosen color");
  LIMNER_CHECK(head.size() == point_offset, "LAS preamble is " << head.size() << " bytes");
  return head;
}

}  // namespace

struct ColoredLasWriter::Impl {
  AtomicFile file;
  Eigen::Vector3d offset;
  uint64_t expected = 0, written = 0;
  std::vector<char> block;
  explicit Impl(const std::string& path) : file(path) {}
};

ColoredLasWriter::ColoredLasWriter(const std::string& path, uint64_t point_count,
                                   const Eigen::Vector3d& lo, const Eigen::Vector3d& hi)
    : path_(path), impl_(std::make_unique<Impl>(path)) {
  impl_->offset = LasOffset(path, lo, hi);
  impl_->expected = point_count;
  const std::vector<char> head = LasPreamble(point_count, impl_->offset, lo, hi);
  impl_->file.stream().write(head.data(), static_cast<std::streamsize>(head.size()));
  impl_->block.reserve(65536 * (kFormat7Size + kExtraBytes));
}

ColoredLasWriter::~ColoredLasWriter() = default;

void ColoredLasWriter::Append(const ColoredCloud& cloud) {
  const Eigen::Vector3d& offset = impl_->offset;
  std::vector<char>& block = impl_->block;
  std::ofstream& out = impl_->file.stream();
  const size_t n = cloud.size();
  LIMNER_CHECK(impl_->written + n <= impl_->expected,
               path_ << ": more points than the " << impl_->expected << " announced");
  for (size_t i = 0; i < n; ++i) {
    Packer p(&block);
    for (int k = 0; k < 3; ++k)
      p.Put<int32_t>(
          static_cast<int32_t>(std::llround((cloud.positions[i][k] - offset[k]) / kScale)));
    p.Put<uint16_t>(0);    // intensity
    p.Put<uint8_t>(0x11);  // return 1 of 1
    p.Put<uint8_t>(0);     // classification flags, scanner channel, direction, edge
    p.Put<uint8_t>(0);     // classification: never classified
    p.Put<uint8_t>(0);     // user data
    p.Put<int16_t>(0);     // scan angle
    p.Put<uint16_t>(0);    // point source id
    p.Put<double>(0.0);    // GPS time
    for (int c = 0; c < 3; ++c) p.Put<uint16_t>(static_cast<uint16_t>(cloud.rgb[i][c] * 257));
    p.Put<uint32_t>(cloud.source_index[i]);
    p.Put<int32_t>(cloud.image_id[i]);
    p.Put<float>(cloud.score[i]);
    if (block.size() >= 65536 * (kFormat7Size + kExtraBytes)) {
      out.write(block.data(), static_cast<std::streamsize>(block.size()));
      block.clear();
    }
  }
  impl_->written += n;
}

void ColoredLasWriter::Commit() {
  LIMNER_CHECK(impl_->written == impl_->expected, path_ << ": " << impl_->written
                                                        << " points written, " << impl_->expected
                                                        << " announced");
  std::vector<char>& block = impl_->block;
  impl_->file.stream().write(block.data(), static_cast<std::streamsize>(block.size()));
  block.clear();
  impl_->file.Commit();
}

void WriteColoredLas(const std::string& path, const ColoredCloud& cloud) {
  const size_t n = cloud.size();
  Eigen::Vector3d lo = Eigen::Vector3d::Zero(), hi = Eigen::Vector3d::Zero();
  if (n > 0) {
    lo = hi = cloud.positions[0];
    for (const Eigen::Vector3d& p : cloud.positions) lo = lo.cwiseMin(p), hi = hi.cwiseMax(p);
  }
  ColoredLasWriter writer(path, n, lo, hi);
  writer.Append(cloud);
  writer.Commit();
}

void ConvertColoredPlyToLas(const std::string& ply_path, const std::string& las_path) {
  // Two passes: the LAS header needs the bounds before the first point.
  Eigen::Vector3d lo = Eigen::Vector3d::Zero(), hi = Eigen::Vector3d::Zero();
  bool first = true;
  const uint64_t n =
      ReadColoredPlyChunks(ply_path, size_t{1} << 20, [&](const ColoredCloud& chunk) {
        for (const Eigen::Vector3d& p : chunk.positions) {
          if (first) lo = hi = p, first = false;
          lo = lo.cwiseMin(p), hi = hi.cwiseMax(p);
        }
      });
  ColoredLasWriter writer(las_path, n, lo, hi);
  ReadColoredPlyChunks(ply_path, size_t{1} << 20,
                       [&](const ColoredCloud& chunk) { writer.Append(chunk); });
  writer.Commit();
}

}  // namespace limner
