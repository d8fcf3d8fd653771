// LAS reader, hand-written from the ASPRS LAS 1.4 R15 specification because
// Debian 12 packages no LAS library (no PDAL, libLAS or LASzip). Only the
// public header block and the point records are read; VLRs and EVLRs are
// skipped (they carry CRS and extra-bytes descriptions Limner does not use).
#include "engine/io/las_io.h"

#include <sys/stat.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <vector>

#include "engine/core/check.h"

static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__,
              "las_io.cc assumes a little-endian host (LAS is little-endian)");

namespace limner {
namespace {

constexpr size_t kBlockBytes = size_t{4} << 20;

// Byte offsets in the public header block.
constexpr size_t kVersionMajor = 24;
constexpr size_t kVersionMinor = 25;
constexpr size_t kHeaderSize = 94;
constexpr size_t kOffsetToPoints = 96;
constexpr size_t kPointFormat = 104;
constexpr size_t kRecordLength = 105;
constexpr size_t kLegacyCount = 107;
constexpr size_t kScale = 131;    // 3 doubles
constexpr size_t kOffset = 155;   // 3 doubles
constexpr size_t kCount64 = 247;  // LAS 1.4
constexpr size_t kHeaderSize12 = 227;
constexpr size_t kHeaderSize13 = 235;
constexpr size_t kHeaderSize14 = 375;

template <typename T>
T Get(const uint8_t* p) {
  T v;
  std::memcpy(&v, p, sizeof(T));
  return v;
}

// Standard record size of each point data format, and where its GPS time
// sits (0 = none). Formats 4/5/9/10 add waveform packets, which are skipped.
struct FormatInfo {
  size_t min_length;
  size_t gps_offset;
};
constexpr FormatInfo kFormats[] = {
    {20, 0},   // 0
    {28, 20},  // 1: + GPS time
    {26, 0},   // 2: + RGB
    {34, 20},  // 3: + GPS time + RGB
    {57, 20},  // 4: 1 + wave packet
    {63, 20},  // 5: 3 + wave packet
    {30, 22},  // 6: LAS 1.4 base, GPS time always present
    {36, 22},  // 7: + RGB
    {38, 22},  // 8: + RGB + NIR
    {59, 22},  // 9: 6 + wave packet
    {67, 22},  // 10: 8 + wave packet
};

class LasPointReader : public PointReader {
 public:
  explicit LasPointReader(const std::string& path) : path_(path) {
    file_ = std::fopen(path.c_str(), "rb");
    if (file_ == nullptr) {
      LIMNER_THROW(path << ": cannot open for reading: " << std::strerror(errno));
    }
    try {
      Open();
    } catch (...) {
      std::fclose(file_);
      file_ = nullptr;
      throw;
    }
  }
  ~LasPointReader() override {
    if (file_ != nullptr) std::fclose(file_);
  }

  const MapHeader& header() const override { return header_; }

  size_t ReadChunk(size_t max_points, PointCloud* out) override {
    const uint64_t remaining = header_.point_count - next_;
    const size_t n = static_cast<size_t>(std::min<uint64_t>(max_points, remaining));
    if (n == 0) return 0;
    const size_t base = out->positions.size();
    out->positions.resize(base + n);
    out->intensity.resize(base + n);
    if (header_.has_timestamp) out->timestamp.resize(base + n);
    const size_t per_block = std::max<size_t>(1, kBlockBytes / record_length_);
    size_t done = 0;
    while (done < n) {
      const size_t k = std::min(n - done, per_block);
      block_.resize(k * record_length_);
      const size_t got = std::fread(block_.data(), 1, block_.size(), file_);
      if (got < block_.size()) {
        const uint64_t at = point_offset_ + next_ * record_length_;
        out->positions.resize(base);
        out->intensity.resize(base);
        if (header_.has_timestamp) out->timestamp.resize(base);
        const uint64_t point = next_ + got / record_length_;
        next_ = header_.point_count;  // nothing sensible can follow
        LIMNER_THROW(path_ << ": truncated: point data ends at byte " << at + got
                           << ", inside point " << point << " of " << header_.point_count);
      }
      const uint8_t* data = block_.data();
      Eigen::Vector3d* pos = out->positions.data() + base + done;
      float* inten = out->intensity.data() + base + done;
      for (size_t i = 0; i < k; ++i) {
        const uint8_t* rec = data + i * record_length_;
        pos[i] = Eigen::Vector3d(Get<int32_t>(rec) * scale_[0] + offset_[0],
                                 Get<int32_t>(rec + 4) * scale_[1] + offset_[1],
                                 Get<int32_t>(rec + 8) * scale_[2] + offset_[2]);
        inten[i] = Get<uint16_t>(rec + 12);
      }
      if (header_.has_timestamp) {
        double* ts = out->timestamp.data() + base + done;
        for (size_t i = 0; i < k; ++i) ts[i] = Get<double>(data + i * record_length_ + gps_offset_);
      }
      next_ += k;
      done += k;
    }
    return n;
  }

 private:
  void Open() {
    struct stat st;
    if (::fstat(::fileno(file_), &st) != 0) {
      LIMNER_THROW(path_ << ": cannot stat: " << std::strerror(errno));
    }
    if (S_ISDIR(st.st_mode)) LIMNER_THROW(path_ << ": is a directory, not a LAS file");
    const uint64_t file_size = static_cast<uint64_t>(st.st_size);

    uint8_t h[kHeaderSize14] = {};
    const size_t got = std::fread(h, 1, sizeof(h), file_);
    if (got < 4 || std::memcmp(h, "LASF", 4) != 0) {
      std::string magic;
      for (size_t i = 0; i < std::min<size_t>(got, 4); ++i) {
        magic += (h[i] >= 32 && h[i] < 127) ? static_cast<char>(h[i]) : '?';
      }
      LIMNER_THROW(path_ << ": not a LAS file (bad magic '" << magic << "', expected 'LASF')");
    }
    if (got < kHeaderSize12) {
      LIMNER_THROW(path_ << ": truncated: the LAS public header needs at least " << kHeaderSize12
                         << " bytes but the file ends at byte " << got);
    }
    const int major = h[kVersionMajor];
    const int minor = h[kVersionMinor];
    if (major != 1 || minor > 4) {
      LIMNER_THROW(path_ << ": unsupported LAS version " << major << "." << minor
                         << " (expected 1.0 to 1.4)");
    }
    const size_t header_size = Get<uint16_t>(h + kHeaderSize);
    const size_t min_header = minor >= 4   ? kHeaderSize14
                              : minor == 3 ? kHeaderSize13
                                           : kHeaderSize12;
    if (header_size < min_header) {
      LIMNER_THROW(path_ << ": LAS " << major << "." << minor << " header size is " << header_size
                         << " bytes, at least " << min_header << " expected");
    }
    if (got < min_header) {
      LIMNER_THROW(path_ << ": truncated: the LAS " << major << "." << minor
                         << " public header needs " << min_header
                         << " bytes but the file ends at byte " << got);
    }
    point_offset_ = Get<uint32_t>(h + kOffsetToPoints);
    if (point_offset_ < header_size) {
      LIMNER_THROW(path_ << ": offset to point data (" << point_offset_
                         << ") is inside the public header (" << header_size << " bytes)");
    }
    const uint8_t format_byte = h[kPointFormat];
    if (format_byte & 0xC0) {
      char hex[8];
      std::snprintf(hex, sizeof(hex), "0x%02x", format_byte);
      LIMNER_THROW(path_ << ": LAZ compressed data is not supported (point data format byte " << hex
                         << " has the compression bits set); decompress it to LAS first");
    }
    const int format = format_byte & 0x3F;
    if (format >= static_cast<int>(sizeof(kFormats) / sizeof(kFormats[0]))) {
      LIMNER_THROW(path_ << ": unsupported LAS point data format " << format
                         << " (supported: 0 to 10)");
    }
    record_length_ = Get<uint16_t>(h + kRecordLength);
    if (record_length_ < kFormats[format].min_length) {
      LIMNER_THROW(path_ << ": point record length " << record_length_ << " is shorter than the "
                         << kFormats[format].min_length << " bytes point data format " << format
                         << " needs");
    }
    gps_offset_ = kFormats[format].gps_offset;

    const uint64_t legacy_count = Get<uint32_t>(h + kLegacyCount);
    uint64_t count = legacy_count;
    if (minor >= 4) {
      const uint64_t count64 = Get<uint64_t>(h + kCount64);
      if (count64 != 0) {
        if (legacy_count != 0 && legacy_count != count64) {
          LIMNER_THROW(path_ << ": legacy point count " << legacy_count
                             << " disagrees with the LAS 1.4 point count " << count64);
        }
        count = count64;
      }
    }
    static const char* const kAxis[3] = {"x", "y", "z"};
    for (int a = 0; a < 3; ++a) {
      scale_[a] = Get<double>(h + kScale + 8 * a);
      offset_[a] = Get<double>(h + kOffset + 8 * a);
      if (!std::isfinite(scale_[a]) || scale_[a] == 0) {
        LIMNER_THROW(path_ << ": " << kAxis[a] << " scale factor is " << scale_[a]
                           << "; scale factors must be finite and non-zero");
      }
      if (!std::isfinite(offset_[a])) {
        LIMNER_THROW(path_ << ": " << kAxis[a] << " offset is " << offset_[a]
                           << "; offsets must be finite");
      }
    }
    const uint64_t available = file_size > point_offset_ ? file_size - point_offset_ : 0;
    if (count > available / record_length_) {
      // Written so that it cannot overflow for absurd counts.
      const long double expected = static_cast<long double>(point_offset_) +
                                   static_cast<long double>(count) * record_length_;
      LIMNER_THROW(path_ << ": truncated: expected " << static_cast<uint64_t>(expected)
                         << " bytes (point data at byte " << point_offset_ << " + " << count
                         << " points x " << record_length_ << " bytes) but the file has "
                         << file_size << " bytes; the data ends at byte " << file_size
                         << ", inside point " << available / record_length_);
    }
    if (::fseeko(file_, static_cast<off_t>(point_offset_), SEEK_SET) != 0) {
      LIMNER_THROW(path_ << ": cannot seek to the point data at byte " << point_offset_);
    }
    header_.point_count = count;
    header_.has_intensity = true;  // every LAS point format has intensity
    header_.has_timestamp = gps_offset_ != 0;
  }

  std::string path_;
  std::FILE* file_ = nullptr;
  MapHeader header_;
  uint64_t point_offset_ = 0;
  size_t record_length_ = 0;
  size_t gps_offset_ = 0;
  double scale_[3] = {1, 1, 1};
  double offset_[3] = {0, 0, 0};
  uint64_t next_ = 0;
  std::vector<uint8_t> block_;
};

}  // namespace

std::unique_ptr<PointReader> OpenLasReader(const std::string& path) {
  return std::make_unique<LasPointReader>(path);
}

}  // namespace limner
