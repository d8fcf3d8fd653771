// PCD reading. PCL does the decoding (ascii, binary, binary_compressed/LZF);
// we parse the header text ourselves first, because PCL reports malformed
// files only as a return code plus a console message, and silently skips
// ascii lines with the wrong number of values. All PCL includes stay here.
//
// PCL has no streaming PCD reader, so OpenPcdReader() loads the whole file and
// ReadChunk() hands out slices of the converted cloud.
#include "engine/io/pcd_io.h"

#include <pcl/PCLPointCloud2.h>
#include <pcl/io/pcd_io.h>
#include <sys/stat.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <sstream>
#include <string_view>
#include <vector>

#include "engine/core/check.h"

namespace limner {
namespace {

constexpr size_t kMaxHeaderBytes = size_t{1} << 20;

enum class PcdData { kAscii, kBinary, kBinaryCompressed };

struct PcdField {
  std::string name;
  size_t size = 0;
  char type = 'F';
  size_t count = 1;
  size_t offset = 0;  // within an interleaved (ascii / binary) record
};

struct PcdHeader {
  std::vector<PcdField> fields;
  uint64_t width = 0;
  uint64_t height = 1;
  uint64_t points = 0;
  PcdData data = PcdData::kAscii;
  size_t point_size = 0;
  uint64_t data_offset = 0;  // first byte after the DATA line
  uint64_t line_count = 0;   // header lines including DATA
};

std::vector<std::string> Tokens(const std::string& line) {
  std::vector<std::string> out;
  std::istringstream in(line);
  std::string tok;
  while (in >> tok) out.push_back(tok);
  return out;
}

uint64_t ParseUnsigned(const std::string& path, uint64_t line_no, const std::string& key,
                       const std::string& tok) {
  if (tok.empty() || tok.find_first_not_of("0123456789") != std::string::npos || tok.size() > 19) {
    const std::string where = line_no > 0 ? " line " + std::to_string(line_no) : "";
    LIMNER_THROW(path << ": header" << where << ": " << key << " value '" << tok
                      << "' is not a non-negative integer");
  }
  return std::stoull(tok);
}

PcdHeader ParsePcdHeader(const std::string& path, uint64_t file_size) {
  std::ifstream in(path, std::ios::binary);
  if (!in) LIMNER_THROW(path << ": cannot open for reading: " << std::strerror(errno));
  // The header is text at the start; read a bounded prefix so that a large
  // non-PCD file without newlines is not slurped.
  std::string text(static_cast<size_t>(std::min<uint64_t>(file_size, kMaxHeaderBytes)), '\0');
  in.read(text.data(), static_cast<std::streamsize>(text.size()));
  text.resize(static_cast<size_t>(in.gcount()));
  PcdHeader h;
  std::vector<std::string> names, sizes, types, counts;
  bool have_width = false, have_points = false, have_data = false, any_key = false;
  std::string line;
  uint64_t line_no = 0;
  size_t pos = 0;
  while (pos < text.size()) {
    size_t nl = text.find('\n', pos);
    if (nl == std::string::npos) {
      if (text.size() == kMaxHeaderBytes) {
        LIMNER_THROW(path << ": no DATA line within the first " << kMaxHeaderBytes
                          << " bytes; not a PCD file?");
      }
      nl = text.size();
    }
    line = text.substr(pos, nl - pos);
    pos = std::min(text.size(), nl + 1);
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const std::vector<std::string> tok = Tokens(line);
    if (tok.empty() || tok[0][0] == '#') continue;
    const std::string& key = tok[0];
    const std::vector<std::string> values(tok.begin() + 1, tok.end());
    if (!any_key && key != "VERSION" && key != "FIELDS") {
      LIMNER_THROW(path << ": not a PCD file (bad magic: line " << line_no
                        << " should start with VERSION or FIELDS)");
    }
    any_key = true;
    if (key == "VERSION") {
      if (values.size() != 1 || (values[0] != "0.7" && values[0] != ".7")) {
        LIMNER_THROW(path << ": header line " << line_no << ": unsupported PCD version '"
                          << (values.empty() ? "" : values[0]) << "' (expected 0.7)");
      }
    } else if (key == "FIELDS" || key == "COLUMNS") {
      names = values;
    } else if (key == "SIZE") {
      sizes = values;
    } else if (key == "TYPE") {
      types = values;
    } else if (key == "COUNT") {
      counts = values;
    } else if (key == "WIDTH") {
      if (values.size() != 1) LIMNER_THROW(path << ": header line " << line_no << ": bad WIDTH");
      h.width = ParseUnsigned(path, line_no, key, values[0]);
      have_width = true;
    } else if (key == "HEIGHT") {
      if (values.size() != 1) LIMNER_THROW(path << ": header line " << line_no << ": bad HEIGHT");
      h.height = ParseUnsigned(path, line_no, key, values[0]);
    } else if (key == "VIEWPOINT") {
      // The sensor pose; the map is already in the world frame.
    } else if (key == "POINTS") {
      if (values.size() != 1) LIMNER_THROW(path << ": header line " << line_no << ": bad POINTS");
      h.points = ParseUnsigned(path, line_no, key, values[0]);
      have_points = true;
    } else if (key == "DATA") {
      const std::string kind = values.empty() ? "" : values[0];
      if (kind == "ascii") {
        h.data = PcdData::kAscii;
      } else if (kind == "binary") {
        h.data = PcdData::kBinary;
      } else if (kind == "binary_compressed") {
        h.data = PcdData::kBinaryCompressed;
      } else {
        LIMNER_THROW(path << ": header line " << line_no << ": unknown DATA kind '" << kind
                          << "' (expected ascii, binary or binary_compressed)");
      }
      have_data = true;
      break;
    } else {
      LIMNER_THROW(path << ": header line " << line_no << ": unknown PCD header keyword '" << key
                        << "'");
    }
  }
  if (!have_data) {
    LIMNER_THROW(path << (any_key ? ": PCD header has no DATA line"
                                  : ": not a PCD file (bad magic: no VERSION/FIELDS header)"));
  }
  h.data_offset = pos;
  h.line_count = line_no;
  if (names.empty()) LIMNER_THROW(path << ": PCD header has no FIELDS line");
  if (sizes.size() != names.size() || types.size() != names.size() ||
      (!counts.empty() && counts.size() != names.size())) {
    LIMNER_THROW(path << ": PCD header lists " << names.size() << " FIELDS but " << sizes.size()
                      << " SIZE, " << types.size() << " TYPE and "
                      << (counts.empty() ? names.size() : counts.size()) << " COUNT entries");
  }
  if (!have_width) LIMNER_THROW(path << ": PCD header has no WIDTH line");
  if (have_points && h.points != h.width * h.height) {
    LIMNER_THROW(path << ": POINTS " << h.points << " disagrees with WIDTH*HEIGHT = " << h.width
                      << "*" << h.height << " = " << h.width * h.height);
  }
  if (!have_points) h.points = h.width * h.height;
  size_t offset = 0;
  for (size_t i = 0; i < names.size(); ++i) {
    PcdField f;
    f.name = names[i];
    f.size = ParseUnsigned(path, 0, "SIZE", sizes[i]);
    f.count = counts.empty() ? 1 : ParseUnsigned(path, 0, "COUNT", counts[i]);
    if (types[i].size() != 1 || std::string("FIU").find(types[i][0]) == std::string::npos) {
      LIMNER_THROW(path << ": field '" << f.name << "' has unknown TYPE '" << types[i]
                        << "' (expected F, I or U)");
    }
    f.type = types[i][0];
    const bool size_ok = f.type == 'F' ? (f.size == 4 || f.size == 8)
                                       : (f.size == 1 || f.size == 2 || f.size == 4 || f.size == 8);
    if (!size_ok) {
      LIMNER_THROW(path << ": field '" << f.name << "' has unsupported SIZE " << f.size
                        << " for TYPE " << f.type);
    }
    if (f.count == 0) LIMNER_THROW(path << ": field '" << f.name << "' has COUNT 0");
    f.offset = offset;
    offset += f.size * f.count;
    h.fields.push_back(f);
  }
  h.point_size = offset;
  for (const char* axis : {"x", "y", "z"}) {
    auto it = std::find_if(h.fields.begin(), h.fields.end(),
                           [&](const PcdField& f) { return f.name == axis; });
    if (it == h.fields.end()) {
      LIMNER_THROW(path << ": PCD has no field '" << axis << "' (x, y and z are required)");
    }
    if (it->type != 'F' || it->count != 1) {
      LIMNER_THROW(path << ": field '" << axis << "' must be F4 or F8 with COUNT 1, not "
                        << it->type << it->size << " COUNT " << it->count);
    }
  }
  return h;
}

// Checks the body against the header; for ascii returns the line number of
// each point (for error messages), since PCL would skip malformed lines.
std::vector<uint64_t> ValidatePcdBody(const std::string& path, const PcdHeader& h,
                                      uint64_t file_size) {
  std::vector<uint64_t> lines;
  const uint64_t body = file_size > h.data_offset ? file_size - h.data_offset : 0;
  if (h.data == PcdData::kBinary) {
    if (h.points > 0 && (h.point_size == 0 || h.points > body / h.point_size)) {
      LIMNER_THROW(path << ": truncated: the header declares " << h.points << " points of "
                        << h.point_size << " bytes from byte " << h.data_offset
                        << " (ending at byte " << h.data_offset + h.points * h.point_size
                        << "), but the data ends at byte " << file_size << ", inside point "
                        << (h.point_size ? body / h.point_size : 0));
    }
  } else if (h.data == PcdData::kBinaryCompressed) {
    std::ifstream in(path, std::ios::binary);
    in.seekg(static_cast<std::streamoff>(h.data_offset));
    uint32_t sizes[2] = {0, 0};
    if (body < 8 || !in.read(reinterpret_cast<char*>(sizes), 8)) {
      LIMNER_THROW(path << ": truncated: binary_compressed data needs an 8-byte size header at "
                           "byte "
                        << h.data_offset << ", but the data ends at byte " << file_size);
    }
    const uint64_t compressed = sizes[0], uncompressed = sizes[1];
    if (h.data_offset + 8 + compressed > file_size) {
      LIMNER_THROW(path << ": truncated: the compressed size field says " << compressed
                        << " bytes from byte " << h.data_offset + 8 << " (ending at byte "
                        << h.data_offset + 8 + compressed << "), but the data ends at byte "
                        << file_size);
    }
    if (uncompressed != h.points * h.point_size) {
      LIMNER_THROW(path << ": the uncompressed size field says " << uncompressed
                        << " bytes, but the header declares " << h.points << " points of "
                        << h.point_size << " bytes = " << h.points * h.point_size);
    }
  } else {
    size_t values_per_line = 0;
    std::vector<const PcdField*> field_of_value;  // names a bad value in the message
    for (const PcdField& f : h.fields) {
      values_per_line += f.count;
      field_of_value.insert(field_of_value.end(), f.count, &f);
    }
    std::ifstream in(path, std::ios::binary);
    in.seekg(static_cast<std::streamoff>(h.data_offset));
    std::string line;
    uint64_t line_no = h.line_count;
    lines.reserve(std::min<uint64_t>(h.points, body / 2 + 1));
    while (lines.size() < h.points && std::getline(in, line)) {
      ++line_no;
      size_t n = 0;
      for (size_t i = 0; i < line.size();) {
        while (i < line.size() && std::isspace(static_cast<unsigned char>(line[i]))) ++i;
        if (i == line.size()) break;
        const size_t begin = i;
        while (i < line.size() && !std::isspace(static_cast<unsigned char>(line[i]))) ++i;
        // PCL's ascii reader turns what it cannot parse into 0 without a word,
        // so every value is checked here ("nan" and "inf" are numbers to it).
        const std::string token = line.substr(begin, i - begin);
        char* end = nullptr;
        std::strtod(token.c_str(), &end);
        if (end != token.c_str() + token.size() && n < field_of_value.size()) {
          LIMNER_THROW(path << ": line " << line_no << " (point " << lines.size() << "): field '"
                            << field_of_value[n]->name << "': cannot parse '" << token.substr(0, 40)
                            << "' as a number");
        }
        ++n;
      }
      if (n == 0) continue;
      if (n != values_per_line) {
        LIMNER_THROW(path << ": line " << line_no << " (point " << lines.size() << "): " << n
                          << " values, the header declares " << values_per_line);
      }
      lines.push_back(line_no);
    }
    if (lines.size() < h.points) {
      LIMNER_THROW(path << ": truncated: the file ends at line " << line_no << " (byte "
                        << file_size << ") after " << lines.size() << " of " << h.points
                        << " points declared in the header");
    }
  }
  return lines;
}

double LoadField(const uint8_t* p, uint8_t datatype) {
  switch (datatype) {
    case pcl::PCLPointField::INT8: {
      int8_t v;
      std::memcpy(&v, p, 1);
      return v;
    }
    case pcl::PCLPointField::UINT8:
      return *p;
    case pcl::PCLPointField::INT16: {
      int16_t v;
      std::memcpy(&v, p, 2);
      return v;
    }
    case pcl::PCLPointField::UINT16: {
      uint16_t v;
      std::memcpy(&v, p, 2);
      return v;
    }
    case pcl::PCLPointField::INT32: {
      int32_t v;
      std::memcpy(&v, p, 4);
      return v;
    }
    case pcl::PCLPointField::UINT32: {
      uint32_t v;
      std::memcpy(&v, p, 4);
      return v;
    }
    case pcl::PCLPointField::INT64: {
      int64_t v;
      std::memcpy(&v, p, 8);
      return static_cast<double>(v);
    }
    case pcl::PCLPointField::UINT64: {
      uint64_t v;
      std::memcpy(&v, p, 8);
      return static_cast<double>(v);
    }
    case pcl::PCLPointField::FLOAT32: {
      float v;
      std::memcpy(&v, p, 4);
      return v;
    }
    case pcl::PCLPointField::FLOAT64: {
      double v;
      std::memcpy(&v, p, 8);
      return v;
    }
  }
  return std::nan("");
}

const pcl::PCLPointField* FindField(const pcl::PCLPointCloud2& cloud,
                                    std::initializer_list<const char*> names) {
  for (const char* name : names) {
    for (const pcl::PCLPointField& f : cloud.fields) {
      if (f.name == name) return &f;
    }
  }
  return nullptr;
}

class PcdPointReader : public PointReader {
 public:
  explicit PcdPointReader(const std::string& path) {
    struct stat st;
    if (::stat(path.c_str(), &st) != 0) {
      LIMNER_THROW(path << ": cannot open for reading: " << std::strerror(errno));
    }
    if (S_ISDIR(st.st_mode)) LIMNER_THROW(path << ": is a directory, not a PCD file");
    const uint64_t file_size = static_cast<uint64_t>(st.st_size);
    const PcdHeader h = ParsePcdHeader(path, file_size);
    const std::vector<uint64_t> lines = ValidatePcdBody(path, h, file_size);

    pcl::PCLPointCloud2 blob;
    {
      pcl::PCDReader reader;
      Eigen::Vector4f origin;
      Eigen::Quaternionf orientation;
      int version = 0;
      int rc = -1;
      try {
        rc = reader.read(path, blob, origin, orientation, version, 0);
      } catch (const std::exception& e) {
        LIMNER_THROW(path << ": PCL could not read the PCD file: " << e.what());
      }
      if (rc < 0) {
        LIMNER_THROW(path << ": PCL could not read the PCD file (error " << rc
                          << "; see its message above)");
      }
    }
    const uint64_t n = static_cast<uint64_t>(blob.width) * blob.height;
    if (n != h.points) {
      LIMNER_THROW(path << ": PCL read " << n << " points but the header declares " << h.points);
    }
    const pcl::PCLPointField* xyz[3] = {FindField(blob, {"x"}), FindField(blob, {"y"}),
                                        FindField(blob, {"z"})};
    static const char* const kAxis[3] = {"x", "y", "z"};
    for (int a = 0; a < 3; ++a) {
      if (xyz[a] == nullptr || (xyz[a]->datatype != pcl::PCLPointField::FLOAT32 &&
                                xyz[a]->datatype != pcl::PCLPointField::FLOAT64)) {
        LIMNER_THROW(path << ": PCL gave no float field '" << kAxis[a] << "'");
      }
    }
    const pcl::PCLPointField* intensity =
        FindField(blob, {"intensity", "reflectivity", "scalar_intensity"});
    const pcl::PCLPointField* timestamp = FindField(blob, {"timestamp", "time", "t", "gps_time"});
    const size_t step = blob.point_step;
    for (const pcl::PCLPointField* f : {xyz[0], xyz[1], xyz[2], intensity, timestamp}) {
      if (f != nullptr &&
          (f->offset + pcl::getFieldSize(f->datatype) > step || blob.data.size() < n * step)) {
        LIMNER_THROW(path << ": PCL returned an inconsistent cloud (field '" << f->name
                          << "' at offset " << f->offset << ", point step " << step << ")");
      }
    }
    header_.point_count = n;
    header_.has_intensity = intensity != nullptr;
    header_.has_timestamp = timestamp != nullptr;
    cloud_.reserve(n, header_.has_intensity, header_.has_timestamp);
    const uint8_t* data = blob.data.data();
    for (uint64_t i = 0; i < n; ++i) {
      const uint8_t* rec = data + i * step;
      const Eigen::Vector3d p(LoadField(rec + xyz[0]->offset, xyz[0]->datatype),
                              LoadField(rec + xyz[1]->offset, xyz[1]->datatype),
                              LoadField(rec + xyz[2]->offset, xyz[2]->datatype));
      if (!(std::isfinite(p.x()) && std::isfinite(p.y()) && std::isfinite(p.z()))) {
        const int a = !std::isfinite(p.x()) ? 0 : !std::isfinite(p.y()) ? 1 : 2;
        ThrowNonFinite(path, h, lines, i, kAxis[a], p[a]);
      }
      cloud_.positions.push_back(p);
      if (intensity) {
        cloud_.intensity.push_back(
            static_cast<float>(LoadField(rec + intensity->offset, intensity->datatype)));
      }
      if (timestamp)
        cloud_.timestamp.push_back(LoadField(rec + timestamp->offset, timestamp->datatype));
    }
  }

  const MapHeader& header() const override { return header_; }

  size_t ReadChunk(size_t max_points, PointCloud* out) override {
    const size_t n =
        static_cast<size_t>(std::min<uint64_t>(max_points, header_.point_count - next_));
    if (n == 0) return 0;
    out->positions.insert(out->positions.end(), cloud_.positions.begin() + next_,
                          cloud_.positions.begin() + next_ + n);
    if (header_.has_intensity) {
      out->intensity.insert(out->intensity.end(), cloud_.intensity.begin() + next_,
                            cloud_.intensity.begin() + next_ + n);
    }
    if (header_.has_timestamp) {
      out->timestamp.insert(out->timestamp.end(), cloud_.timestamp.begin() + next_,
                            cloud_.timestamp.begin() + next_ + n);
    }
    next_ += n;
    if (next_ == header_.point_count) cloud_ = PointCloud();  // release the memory early
    return n;
  }

 private:
  [[noreturn]] static void ThrowNonFinite(const std::string& path, const PcdHeader& h,
                                          const std::vector<uint64_t>& lines, uint64_t i,
                                          const char* axis, double value) {
    const PcdField& f = *std::find_if(h.fields.begin(), h.fields.end(),
                                      [&](const PcdField& f) { return f.name == axis; });
    std::ostringstream where;
    if (h.data == PcdData::kAscii) {
      where << "line " << lines[i];
    } else if (h.data == PcdData::kBinary) {
      where << "byte offset " << h.data_offset + i * h.point_size + f.offset;
    } else {
      // binary_compressed stores each field as one array.
      uint64_t field_start = 0;
      for (const PcdField& g : h.fields) {
        if (&g == &f) break;
        field_start += g.size * g.count * h.points;
      }
      where << "byte offset " << field_start + i * f.size << " of the decompressed data";
    }
    LIMNER_THROW(path << ": point " << i << " (" << where.str() << "): coordinate " << axis
                      << " is " << NonFiniteName(value) << "; coordinates must be finite");
  }

  MapHeader header_;
  PointCloud cloud_;
  size_t next_ = 0;
};

}  // namespace

std::unique_ptr<PointReader> OpenPcdReader(const std::string& path) {
  return std::make_unique<PcdPointReader>(path);
}

}  // namespace limner
