// PLY I/O. The reader is a small hand-written parser rather than a library
// (tinyply / happly read whole elements into memory; maps have 100M+ points):
// the header is parsed once, elements before `vertex` are skipped (seeking
// over fixed-size ones, walking list counts otherwise), and the vertex element
// is decoded from 4 MB blocks (binary) or buffered lines (ascii).
#include "engine/io/ply_io.h"

#include <sys/stat.h>

#include <algorithm>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <initializer_list>
#include <limits>
#include <sstream>
#include <string_view>
#include <vector>

#include "engine/core/check.h"
#include "engine/io/atomic_file.h"

static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__,
              "ply_io.cc assumes a little-endian host (binary_little_endian is copied as is)");

namespace limner {
namespace {

constexpr size_t kBlockBytes = size_t{4} << 20;
constexpr size_t kMaxLineBytes = size_t{64} << 20;
constexpr size_t kMaxHeaderBytes = size_t{16} << 20;

// ---------------------------------------------------------------------------
// Buffered file access with an exact logical offset (for error messages).

class BufferedFile {
 public:
  explicit BufferedFile(const std::string& path) : path_(path) {
    file_ = std::fopen(path.c_str(), "rb");
    if (file_ == nullptr) {
      LIMNER_THROW(path << ": cannot open for reading: " << std::strerror(errno));
    }
    struct stat st;
    if (::fstat(::fileno(file_), &st) != 0) {
      const int err = errno;
      std::fclose(file_);
      LIMNER_THROW(path << ": cannot stat: " << std::strerror(err));
    }
    if (S_ISDIR(st.st_mode)) {
      std::fclose(file_);
      LIMNER_THROW(path << ": is a directory, not a PLY file");
    }
    size_ = static_cast<uint64_t>(st.st_size);
    buf_.resize(kBlockBytes);
  }
  ~BufferedFile() { std::fclose(file_); }
  BufferedFile(const BufferedFile&) = delete;
  BufferedFile& operator=(const BufferedFile&) = delete;

  uint64_t size() const { return size_; }
  // Logical offset of the next unread byte.
  uint64_t Tell() const { return buf_start_ + pos_; }

  // Next line without its '\n' (and a trailing '\r'); valid until the next
  // call. False at the end of the file.
  bool ReadLine(std::string_view* line) {
    size_t scan = pos_;
    for (;;) {
      const char* begin = buf_.data() + scan;
      const void* nl = std::memchr(begin, '\n', end_ - scan);
      if (nl != nullptr) {
        const size_t len = static_cast<const char*>(nl) - (buf_.data() + pos_);
        *line = std::string_view(buf_.data() + pos_, len);
        pos_ += len + 1;
        if (!line->empty() && line->back() == '\r') line->remove_suffix(1);
        return true;
      }
      const size_t scanned = end_ - pos_;
      if (FillMore() == 0) {
        if (pos_ == end_) return false;
        *line = std::string_view(buf_.data() + pos_, end_ - pos_);
        pos_ = end_;
        if (!line->empty() && line->back() == '\r') line->remove_suffix(1);
        return true;
      }
      scan = scanned;  // after compaction the unread bytes start at 0
    }
  }

  // Reads up to n bytes; returns how many were read (short only at the end).
  size_t Read(void* dst, size_t n) {
    char* out = static_cast<char*>(dst);
    size_t done = 0;
    const size_t buffered = std::min(n, end_ - pos_);
    std::memcpy(out, buf_.data() + pos_, buffered);
    pos_ += buffered;
    done += buffered;
    if (done == n) return done;
    // Buffer is empty: read the rest straight into dst.
    buf_start_ += end_;
    pos_ = end_ = 0;
    while (done < n) {
      const size_t got = std::fread(out + done, 1, n - done, file_);
      buf_start_ += got;
      done += got;
      if (got == 0) break;
    }
    return done;
  }

  // Skips up to n bytes; returns how many were skipped (short at the end).
  uint64_t Skip(uint64_t n) {
    const uint64_t buffered = std::min<uint64_t>(n, end_ - pos_);
    pos_ += buffered;
    if (buffered == n) return n;
    const uint64_t here = buf_start_ + end_;
    const uint64_t target = std::min<uint64_t>(size_, here + (n - buffered));
    buf_start_ = target;
    pos_ = end_ = 0;
    if (::fseeko(file_, static_cast<off_t>(target), SEEK_SET) != 0) {
      LIMNER_THROW(path_ << ": cannot seek to byte " << target << ": " << std::strerror(errno));
    }
    return buffered + (target - here);
  }

 private:
  // Moves unread bytes to the front and reads more; returns bytes added.
  size_t FillMore() {
    if (pos_ > 0) {
      std::memmove(buf_.data(), buf_.data() + pos_, end_ - pos_);
      buf_start_ += pos_;
      end_ -= pos_;
      pos_ = 0;
    }
    if (end_ == buf_.size()) {
      if (buf_.size() >= kMaxLineBytes) {
        LIMNER_THROW(path_ << ": line starting at byte " << buf_start_ << " is longer than "
                           << kMaxLineBytes << " bytes");
      }
      buf_.resize(buf_.size() * 2);
    }
    const size_t got = std::fread(buf_.data() + end_, 1, buf_.size() - end_, file_);
    if (got == 0 && std::ferror(file_)) {
      LIMNER_THROW(path_ << ": read error at byte " << (buf_start_ + end_) << ": "
                         << std::strerror(errno));
    }
    end_ += got;
    return got;
  }

  std::string path_;
  std::FILE* file_ = nullptr;
  uint64_t size_ = 0;
  std::vector<char> buf_;
  size_t pos_ = 0;
  size_t end_ = 0;
  uint64_t buf_start_ = 0;  // file offset of buf_[0]; file position == buf_start_ + end_
};

// ---------------------------------------------------------------------------
// Header.

enum class PlyType : uint8_t {
  kInt8,
  kUint8,
  kInt16,
  kUint16,
  kInt32,
  kUint32,
  kFloat32,
  kFloat64
};

size_t TypeSize(PlyType t) {
  switch (t) {
    case PlyType::kInt8:
    case PlyType::kUint8:
      return 1;
    case PlyType::kInt16:
    case PlyType::kUint16:
      return 2;
    case PlyType::kInt32:
    case PlyType::kUint32:
    case PlyType::kFloat32:
      return 4;
    case PlyType::kFloat64:
      return 8;
  }
  return 0;
}

bool ParsePlyType(std::string_view s, PlyType* t) {
  struct Entry {
    const char* name;
    PlyType type;
  };
  static constexpr Entry kTypes[] = {
      {"char", PlyType::kInt8},      {"int8", PlyType::kInt8},       {"uchar", PlyType::kUint8},
      {"uint8", PlyType::kUint8},    {"short", PlyType::kInt16},     {"int16", PlyType::kInt16},
      {"ushort", PlyType::kUint16},  {"uint16", PlyType::kUint16},   {"int", PlyType::kInt32},
      {"int32", PlyType::kInt32},    {"uint", PlyType::kUint32},     {"uint32", PlyType::kUint32},
      {"float", PlyType::kFloat32},  {"float32", PlyType::kFloat32}, {"double", PlyType::kFloat64},
      {"float64", PlyType::kFloat64}};
  for (const Entry& e : kTypes) {
    if (s == e.name) {
      *t = e.type;
      return true;
    }
  }
  return false;
}

bool IsFloatType(PlyType t) { return t == PlyType::kFloat32 || t == PlyType::kFloat64; }

enum class PlyFormat { kAscii, kBinaryLittleEndian, kBinaryBigEndian };

struct PlyProperty {
  std::string name;
  std::string type_name;
  PlyType type = PlyType::kFloat32;
  bool is_list = false;
  PlyType count_type = PlyType::kUint8;
  size_t offset = 0;  // within a fixed-size binary record
};

struct PlyElement {
  std::string name;
  uint64_t count = 0;
  std::vector<PlyProperty> properties;
  bool fixed_size = true;  // no list properties
  size_t stride = 0;       // bytes per record when fixed_size
};

struct PlyHeader {
  PlyFormat format = PlyFormat::kAscii;
  std::vector<PlyElement> elements;
  uint64_t data_offset = 0;
  uint64_t line_count = 0;  // header lines including end_header
};

std::vector<std::string_view> SplitWhitespace(std::string_view line) {
  std::vector<std::string_view> tokens;
  size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && (line[i] == ' ' || line[i] == '\t')) ++i;
    size_t j = i;
    while (j < line.size() && line[j] != ' ' && line[j] != '\t') ++j;
    if (j > i) tokens.push_back(line.substr(i, j - i));
    i = j;
  }
  return tokens;
}

PlyHeader ParsePlyHeader(BufferedFile& file, const std::string& path) {
  PlyHeader header;
  std::string_view line;
  if (!file.ReadLine(&line)) LIMNER_THROW(path << ": empty file, not a PLY file");
  while (!line.empty() && (line.back() == ' ' || line.back() == '\t')) line.remove_suffix(1);
  if (line != "ply") {
    LIMNER_THROW(path << ": not a PLY file (bad magic: the first line must be 'ply')");
  }
  uint64_t line_no = 1;
  bool have_format = false;
  bool ended = false;
  while (file.ReadLine(&line)) {
    ++line_no;
    if (file.Tell() > kMaxHeaderBytes) {
      LIMNER_THROW(path << ": PLY header longer than " << kMaxHeaderBytes
                        << " bytes without 'end_header'");
    }
    const std::vector<std::string_view> tok = SplitWhitespace(line);
    if (tok.empty()) continue;
    const std::string_view key = tok[0];
    if (key == "comment" || key == "obj_info") continue;
    if (key == "end_header") {
      ended = true;
      break;
    }
    if (key == "format") {
      if (tok.size() != 3) {
        LIMNER_THROW(path << ": header line " << line_no << ": malformed format line '" << line
                          << "'");
      }
      if (tok[1] == "ascii") {
        header.format = PlyFormat::kAscii;
      } else if (tok[1] == "binary_little_endian") {
        header.format = PlyFormat::kBinaryLittleEndian;
      } else if (tok[1] == "binary_big_endian") {
        header.format = PlyFormat::kBinaryBigEndian;
      } else {
        LIMNER_THROW(path << ": header line " << line_no << ": unknown PLY format '" << tok[1]
                          << "' (expected ascii, binary_little_endian or binary_big_endian)");
      }
      if (tok[2] != "1.0" && tok[2] != "1") {
        LIMNER_THROW(path << ": header line " << line_no << ": unsupported PLY version '" << tok[2]
                          << "' (expected 1.0)");
      }
      have_format = true;
    } else if (key == "element") {
      if (tok.size() != 3) {
        LIMNER_THROW(path << ": header line " << line_no << ": malformed element line '" << line
                          << "'");
      }
      PlyElement element;
      element.name = std::string(tok[1]);
      const auto [ptr, ec] =
          std::from_chars(tok[2].data(), tok[2].data() + tok[2].size(), element.count);
      if (ec != std::errc() || ptr != tok[2].data() + tok[2].size()) {
        LIMNER_THROW(path << ": header line " << line_no << ": element '" << element.name
                          << "' has an invalid count '" << tok[2] << "'");
      }
      header.elements.push_back(std::move(element));
    } else if (key == "property") {
      if (header.elements.empty()) {
        LIMNER_THROW(path << ": header line " << line_no << ": property before any element");
      }
      PlyElement& element = header.elements.back();
      PlyProperty prop;
      if (tok.size() >= 2 && tok[1] == "list") {
        if (tok.size() != 5) {
          LIMNER_THROW(path << ": header line " << line_no << ": malformed list property '" << line
                            << "'");
        }
        prop.is_list = true;
        prop.name = std::string(tok[4]);
        prop.type_name = std::string(tok[3]);
        if (!ParsePlyType(tok[2], &prop.count_type) || IsFloatType(prop.count_type)) {
          LIMNER_THROW(path << ": header line " << line_no << ": list property '" << prop.name
                            << "' of element '" << element.name << "' has unsupported count type '"
                            << tok[2] << "'");
        }
        if (!ParsePlyType(tok[3], &prop.type)) {
          LIMNER_THROW(path << ": header line " << line_no << ": list property '" << prop.name
                            << "' of element '" << element.name << "' has unknown type '" << tok[3]
                            << "'");
        }
      } else {
        if (tok.size() != 3) {
          LIMNER_THROW(path << ": header line " << line_no << ": malformed property line '" << line
                            << "'");
        }
        prop.name = std::string(tok[2]);
        prop.type_name = std::string(tok[1]);
        if (!ParsePlyType(tok[1], &prop.type)) {
          LIMNER_THROW(path << ": header line " << line_no << ": property '" << prop.name
                            << "' of element '" << element.name << "' has unknown type '" << tok[1]
                            << "'");
        }
      }
      for (const PlyProperty& other : element.properties) {
        if (other.name == prop.name) {
          LIMNER_THROW(path << ": header line " << line_no << ": element '" << element.name
                            << "' declares property '" << prop.name << "' twice");
        }
      }
      element.properties.push_back(std::move(prop));
    } else {
      LIMNER_THROW(path << ": header line " << line_no << ": unknown PLY header keyword '" << key
                        << "'");
    }
  }
  if (!ended) LIMNER_THROW(path << ": PLY header has no 'end_header' line");
  if (!have_format) LIMNER_THROW(path << ": PLY header has no 'format' line");
  for (PlyElement& element : header.elements) {
    size_t offset = 0;
    for (PlyProperty& prop : element.properties) {
      if (prop.is_list) element.fixed_size = false;
      prop.offset = offset;
      offset += TypeSize(prop.type);
    }
    element.stride = offset;
  }
  header.data_offset = file.Tell();
  header.line_count = line_no;
  return header;
}

// ---------------------------------------------------------------------------
// Scalar decoding.

template <bool kSwap>
inline double LoadScalar(const uint8_t* p, PlyType t) {
  switch (t) {
    case PlyType::kInt8:
      return static_cast<int8_t>(*p);
    case PlyType::kUint8:
      return *p;
    case PlyType::kInt16:
    case PlyType::kUint16: {
      uint16_t v;
      std::memcpy(&v, p, 2);
      if (kSwap) v = __builtin_bswap16(v);
      return t == PlyType::kInt16 ? static_cast<double>(static_cast<int16_t>(v)) : v;
    }
    case PlyType::kInt32:
    case PlyType::kUint32: {
      uint32_t v;
      std::memcpy(&v, p, 4);
      if (kSwap) v = __builtin_bswap32(v);
      return t == PlyType::kInt32 ? static_cast<double>(static_cast<int32_t>(v)) : v;
    }
    case PlyType::kFloat32: {
      uint32_t v;
      std::memcpy(&v, p, 4);
      if (kSwap) v = __builtin_bswap32(v);
      float f;
      std::memcpy(&f, &v, 4);
      return f;
    }
    case PlyType::kFloat64: {
      uint64_t v;
      std::memcpy(&v, p, 8);
      if (kSwap) v = __builtin_bswap64(v);
      double d;
      std::memcpy(&d, &v, 8);
      return d;
    }
  }
  return 0;
}

// A count of a list property (integer type).
uint64_t LoadCount(const uint8_t* p, PlyType t, bool swap) {
  const double v = swap ? LoadScalar<true>(p, t) : LoadScalar<false>(p, t);
  return v < 0 ? 0 : static_cast<uint64_t>(v);
}

// ---------------------------------------------------------------------------
// The vertex element as a stream of blocks.

class PlyVertexStream {
 public:
  explicit PlyVertexStream(const std::string& path) : path_(path), file_(path) {
    header_ = ParsePlyHeader(file_, path);
    line_ = header_.line_count;
    int vertex_index = -1;
    for (size_t i = 0; i < header_.elements.size(); ++i) {
      if (header_.elements[i].name == "vertex") {
        vertex_index = static_cast<int>(i);
        break;
      }
    }
    if (vertex_index < 0) LIMNER_THROW(path << ": PLY header declares no 'vertex' element");
    vertex_ = &header_.elements[vertex_index];
    for (const PlyProperty& prop : vertex_->properties) {
      if (prop.is_list) {
        LIMNER_THROW(path << ": list property '" << prop.name
                          << "' in element 'vertex' is not supported");
      }
    }
    for (int i = 0; i < vertex_index; ++i) SkipElement(header_.elements[i]);
    vertex_start_ = file_.Tell();
    remaining_ = vertex_->count;
    CheckBodySize();
  }

  const std::string& path() const { return path_; }
  const PlyElement& vertex() const { return *vertex_; }
  bool binary() const { return header_.format != PlyFormat::kAscii; }
  bool swap() const { return header_.format == PlyFormat::kBinaryBigEndian; }
  uint64_t remaining() const { return remaining_; }

  // Index of the first property among names (in that order of preference), -1 if none.
  int Find(std::initializer_list<std::string_view> names) const {
    for (std::string_view name : names) {
      for (size_t i = 0; i < vertex_->properties.size(); ++i) {
        if (vertex_->properties[i].name == name) return static_cast<int>(i);
      }
    }
    return -1;
  }

  // Binary: reads up to max records; *data points at the first. Returns the
  // record count (0 at the end). block_index()/block_offset() locate them.
  size_t NextBinaryBlock(size_t max, const uint8_t** data) {
    const size_t stride = vertex_->stride;
    const size_t per_block = std::max<size_t>(1, kBlockBytes / std::max<size_t>(stride, 1));
    const size_t k = static_cast<size_t>(std::min<uint64_t>({max, remaining_, per_block}));
    if (k == 0) return 0;
    block_index_ = vertex_->count - remaining_;
    block_offset_ = file_.Tell();
    block_.resize(k * stride);
    const size_t got = file_.Read(block_.data(), k * stride);
    if (got < k * stride) {
      ThrowTruncated(block_index_ + got / stride, block_offset_ + got);
    }
    remaining_ -= k;
    *data = block_.data();
    return k;
  }

  // Ascii: parses up to max lines into values (k rows of property-count
  // doubles). Float properties are rounded to float as binary ones would be.
  size_t NextAsciiBlock(size_t max, const double** values) {
    const size_t np = vertex_->properties.size();
    const size_t k = static_cast<size_t>(std::min<uint64_t>({max, remaining_, 65536}));
    if (k == 0) return 0;
    block_index_ = vertex_->count - remaining_;
    values_.resize(k * np);
    lines_.resize(k);
    std::string_view line;
    for (size_t row = 0; row < k;) {
      if (!file_.ReadLine(&line)) {
        LIMNER_THROW(path_ << ": truncated: the file ends at line " << line_ << " (byte "
                           << file_.Tell() << ") after " << (block_index_ + row) << " of "
                           << vertex_->count << " vertices declared in the header");
      }
      ++line_;
      const char* p = line.data();
      const char* end = p + line.size();
      size_t j = 0;
      double* out = values_.data() + row * np;
      for (;;) {
        while (p < end && (*p == ' ' || *p == '\t')) ++p;
        if (p == end) break;
        if (j == np) {
          LIMNER_THROW(path_ << ": line " << line_ << " (vertex " << (block_index_ + row)
                             << "): more than the " << np << " values the header declares");
        }
        const char* tok_end = p;
        while (tok_end < end && *tok_end != ' ' && *tok_end != '\t') ++tok_end;
        if (*p == '+' && tok_end - p > 1) ++p;  // from_chars rejects a leading '+'
        double v;
        const auto [ptr, ec] = std::from_chars(p, tok_end, v);
        if (ec == std::errc::result_out_of_range && ptr == tok_end) {
          v = std::strtod(std::string(p, tok_end).c_str(), nullptr);  // +-inf or a denormal
        } else if (ec != std::errc() || ptr != tok_end) {
          LIMNER_THROW(path_ << ": line " << line_ << " (vertex " << (block_index_ + row)
                             << "): property '" << vertex_->properties[j].name
                             << "': cannot parse '" << std::string_view(p, tok_end - p)
                             << "' as a number");
        }
        if (vertex_->properties[j].type == PlyType::kFloat32) v = static_cast<float>(v);
        out[j++] = v;
        p = tok_end;
      }
      if (j == 0) continue;  // blank line
      if (j != np) {
        LIMNER_THROW(path_ << ": line " << line_ << " (vertex " << (block_index_ + row)
                           << "): " << j << " values, the header declares " << np << " (missing '"
                           << vertex_->properties[j].name << "')");
      }
      lines_[row] = line_;
      ++row;
    }
    remaining_ -= k;
    *values = values_.data();
    return k;
  }

  uint64_t block_index() const { return block_index_; }
  uint64_t block_offset() const { return block_offset_; }
  uint64_t line_of_row(size_t row) const { return lines_[row]; }

 private:
  [[noreturn]] void ThrowTruncated(uint64_t vertex, uint64_t end_offset) {
    LIMNER_THROW(path_ << ": truncated: the header declares " << vertex_->count << " vertices of "
                       << vertex_->stride << " bytes starting at byte " << vertex_start_
                       << " (ending at byte " << vertex_start_ + vertex_->count * vertex_->stride
                       << "), but the data ends at byte " << end_offset << ", inside vertex "
                       << vertex);
  }

  void CheckBodySize() {
    const uint64_t available = file_.size() > vertex_start_ ? file_.size() - vertex_start_ : 0;
    if (binary()) {
      if (vertex_->stride == 0) {
        LIMNER_THROW(path_ << ": element 'vertex' has no properties");
      }
      if (vertex_->count > available / vertex_->stride) {
        ThrowTruncated(available / vertex_->stride, file_.size());
      }
    } else {
      // Each ascii value takes at least one character and one separator.
      const uint64_t np = vertex_->properties.size();
      if (np == 0) LIMNER_THROW(path_ << ": element 'vertex' has no properties");
      if (vertex_->count > 0 && vertex_->count > (available + 1) / (2 * np)) {
        LIMNER_THROW(path_ << ": truncated: the header declares " << vertex_->count
                           << " vertices but only " << available
                           << " bytes of ascii data follow from byte " << vertex_start_
                           << " (the data ends at byte " << file_.size() << ")");
      }
    }
  }

  void SkipElement(const PlyElement& element) {
    const uint64_t start = file_.Tell();
    if (!binary()) {
      std::string_view line;
      for (uint64_t i = 0; i < element.count; ++i) {
        if (!file_.ReadLine(&line)) {
          LIMNER_THROW(path_ << ": truncated: the file ends at line " << line_ << " (byte "
                             << file_.Tell() << ") inside element '" << element.name << "' (" << i
                             << " of " << element.count << " lines)");
        }
        ++line_;
      }
      return;
    }
    if (element.fixed_size) {
      const uint64_t available = file_.size() > start ? file_.size() - start : 0;
      if (element.stride > 0 && element.count > available / element.stride) {
        LIMNER_THROW(path_ << ": truncated: element '" << element.name << "' declares "
                           << element.count << " records of " << element.stride
                           << " bytes from byte " << start << ", but the data ends at byte "
                           << file_.size());
      }
      file_.Skip(element.count * element.stride);
      return;
    }
    uint8_t count_bytes[8];
    for (uint64_t i = 0; i < element.count; ++i) {
      for (const PlyProperty& prop : element.properties) {
        uint64_t skip = TypeSize(prop.type);
        if (prop.is_list) {
          const size_t cs = TypeSize(prop.count_type);
          if (file_.Read(count_bytes, cs) != cs) ThrowTruncatedElement(element, i, start);
          skip *= LoadCount(count_bytes, prop.count_type, swap());
        }
        if (file_.Skip(skip) != skip) ThrowTruncatedElement(element, i, start);
      }
    }
  }

  [[noreturn]] void ThrowTruncatedElement(const PlyElement& element, uint64_t i, uint64_t start) {
    LIMNER_THROW(path_ << ": truncated: element '" << element.name << "' (from byte " << start
                       << ", " << element.count << " records declared) ends at byte "
                       << file_.Tell() << ", inside record " << i);
  }

  std::string path_;
  BufferedFile file_;
  PlyHeader header_;
  const PlyElement* vertex_ = nullptr;
  uint64_t vertex_start_ = 0;
  uint64_t remaining_ = 0;
  uint64_t line_ = 0;  // last line read (ascii)
  uint64_t block_index_ = 0;
  uint64_t block_offset_ = 0;
  std::vector<uint8_t> block_;
  std::vector<double> values_;
  std::vector<uint64_t> lines_;
};

// One property of the vertex record, located for both binary and ascii.
struct Field {
  int index = -1;
  size_t offset = 0;
  PlyType type = PlyType::kFloat32;
  bool present() const { return index >= 0; }
};

Field MakeField(const PlyVertexStream& s, int index) {
  Field f;
  f.index = index;
  if (index >= 0) {
    f.offset = s.vertex().properties[index].offset;
    f.type = s.vertex().properties[index].type;
  }
  return f;
}

Field RequireCoordinate(const PlyVertexStream& s, const char* name) {
  const int index = s.Find({name});
  if (index < 0) {
    LIMNER_THROW(s.path() << ": element 'vertex' has no property '" << name
                          << "' (x, y and z are required)");
  }
  const PlyProperty& prop = s.vertex().properties[index];
  if (!IsFloatType(prop.type)) {
    LIMNER_THROW(s.path() << ": property '" << name << "' has type '" << prop.type_name
                          << "'; x, y and z must be float or double");
  }
  return MakeField(s, index);
}

const char* AxisName(int axis) { return axis == 0 ? "x" : axis == 1 ? "y" : "z"; }

[[noreturn]] void ThrowNonFiniteBinary(const PlyVertexStream& s, uint64_t vertex,
                                       uint64_t vertex_offset, const Field* xyz,
                                       const Eigen::Vector3d& p) {
  int axis = 0;
  while (axis < 2 && std::isfinite(p[axis])) ++axis;
  LIMNER_THROW(s.path() << ": vertex " << vertex << " (byte offset " << vertex_offset
                        << "): coordinate " << AxisName(axis) << " is " << NonFiniteName(p[axis])
                        << " (at byte " << vertex_offset + xyz[axis].offset
                        << "); coordinates must be finite");
}

[[noreturn]] void ThrowNonFiniteAscii(const PlyVertexStream& s, uint64_t vertex, uint64_t line,
                                      const Eigen::Vector3d& p) {
  int axis = 0;
  while (axis < 2 && std::isfinite(p[axis])) ++axis;
  LIMNER_THROW(s.path() << ": line " << line << " (vertex " << vertex << "): coordinate "
                        << AxisName(axis) << " is " << NonFiniteName(p[axis])
                        << "; coordinates must be finite");
}

inline bool AllFinite(const Eigen::Vector3d& p) {
  return std::isfinite(p.x()) && std::isfinite(p.y()) && std::isfinite(p.z());
}

// ---------------------------------------------------------------------------
// Map reader.

class PlyPointReader : public PointReader {
 public:
  explicit PlyPointReader(const std::string& path) : stream_(path) {
    xyz_[0] = RequireCoordinate(stream_, "x");
    xyz_[1] = RequireCoordinate(stream_, "y");
    xyz_[2] = RequireCoordinate(stream_, "z");
    intensity_ =
        MakeField(stream_, stream_.Find({"intensity", "reflectivity", "scalar_intensity"}));
    timestamp_ = MakeField(stream_, stream_.Find({"timestamp", "time", "t", "gps_time"}));
    header_.point_count = stream_.vertex().count;
    header_.has_intensity = intensity_.present();
    header_.has_timestamp = timestamp_.present();
  }

  const MapHeader& header() const override { return header_; }

  size_t ReadChunk(size_t max_points, PointCloud* out) override {
    if (failed_) {
      LIMNER_THROW(stream_.path() << ": the reader cannot continue after an earlier error");
    }
    const size_t n = static_cast<size_t>(std::min<uint64_t>(max_points, stream_.remaining()));
    if (n == 0) return 0;
    const size_t base = out->positions.size();
    out->positions.resize(base + n);
    if (header_.has_intensity) out->intensity.resize(base + n);
    if (header_.has_timestamp) out->timestamp.resize(base + n);
    try {
      size_t done = 0;
      while (done < n) {
        size_t k;
        if (stream_.binary()) {
          const uint8_t* data;
          k = stream_.NextBinaryBlock(n - done, &data);
          if (stream_.swap()) {
            DecodeBinary<true>(data, k, out, base + done);
          } else {
            DecodeBinary<false>(data, k, out, base + done);
          }
        } else {
          const double* values;
          k = stream_.NextAsciiBlock(n - done, &values);
          DecodeAscii(values, k, out, base + done);
        }
        done += k;
      }
    } catch (...) {
      failed_ = true;
      out->positions.resize(base);
      if (header_.has_intensity) out->intensity.resize(base);
      if (header_.has_timestamp) out->timestamp.resize(base);
      throw;
    }
    return n;
  }

 private:
  template <bool kSwap>
  void DecodeBinary(const uint8_t* data, size_t k, PointCloud* out, size_t at) {
    const size_t stride = stream_.vertex().stride;
    Eigen::Vector3d* pos = out->positions.data() + at;
    for (size_t i = 0; i < k; ++i) {
      const uint8_t* rec = data + i * stride;
      Eigen::Vector3d p(LoadScalar<kSwap>(rec + xyz_[0].offset, xyz_[0].type),
                        LoadScalar<kSwap>(rec + xyz_[1].offset, xyz_[1].type),
                        LoadScalar<kSwap>(rec + xyz_[2].offset, xyz_[2].type));
      if (!AllFinite(p)) {
        ThrowNonFiniteBinary(stream_, stream_.block_index() + i,
                             stream_.block_offset() + i * stride, xyz_, p);
      }
      pos[i] = p;
    }
    if (intensity_.present()) {
      float* dst = out->intensity.data() + at;
      for (size_t i = 0; i < k; ++i) {
        dst[i] = static_cast<float>(
            LoadScalar<kSwap>(data + i * stride + intensity_.offset, intensity_.type));
      }
    }
    if (timestamp_.present()) {
      double* dst = out->timestamp.data() + at;
      for (size_t i = 0; i < k; ++i) {
        dst[i] = LoadScalar<kSwap>(data + i * stride + timestamp_.offset, timestamp_.type);
      }
    }
  }

  void DecodeAscii(const double* values, size_t k, PointCloud* out, size_t at) {
    const size_t np = stream_.vertex().properties.size();
    for (size_t i = 0; i < k; ++i) {
      const double* row = values + i * np;
      const Eigen::Vector3d p(row[xyz_[0].index], row[xyz_[1].index], row[xyz_[2].index]);
      if (!AllFinite(p)) {
        ThrowNonFiniteAscii(stream_, stream_.block_index() + i, stream_.line_of_row(i), p);
      }
      out->positions[at + i] = p;
      if (intensity_.present()) out->intensity[at + i] = static_cast<float>(row[intensity_.index]);
      if (timestamp_.present()) out->timestamp[at + i] = row[timestamp_.index];
    }
  }

  PlyVertexStream stream_;
  MapHeader header_;
  Field xyz_[3];
  Field intensity_;
  Field timestamp_;
  bool failed_ = false;
};

// ---------------------------------------------------------------------------
// Writing helpers.

class BlockWriter {
 public:
  explicit BlockWriter(std::ofstream* out) : out_(out) { buf_.reserve(kBlockBytes + 64); }
  template <typename T>
  void Put(T v) {
    const size_t at = buf_.size();
    buf_.resize(at + sizeof(T));
    std::memcpy(buf_.data() + at, &v, sizeof(T));
  }
  void MaybeFlush() {
    if (buf_.size() >= kBlockBytes) Flush();
  }
  void Flush() {
    out_->write(buf_.data(), static_cast<std::streamsize>(buf_.size()));
    buf_.clear();
  }

 private:
  std::ofstream* out_;
  std::vector<char> buf_;
};

uint8_t ClampToByte(double v) {
  if (!(v > 0)) return 0;
  if (v >= 255) return 255;
  return static_cast<uint8_t>(std::lround(v));
}

}  // namespace

std::unique_ptr<PointReader> OpenPlyReader(const std::string& path) {
  return std::make_unique<PlyPointReader>(path);
}

uint64_t ReadColoredPlyChunks(const std::string& path, size_t chunk_points,
                              const std::function<void(const ColoredCloud&)>& consume) {
  LIMNER_CHECK(chunk_points > 0, "ReadColoredPlyChunks: chunk_points must be > 0");
  PlyVertexStream s(path);
  const Field xyz[3] = {RequireCoordinate(s, "x"), RequireCoordinate(s, "y"),
                        RequireCoordinate(s, "z")};
  Field rgb[3] = {MakeField(s, s.Find({"red", "r", "diffuse_red"})),
                  MakeField(s, s.Find({"green", "g", "diffuse_green"})),
                  MakeField(s, s.Find({"blue", "b", "diffuse_blue"}))};
  static const char* const kColorNames[3] = {"red", "green", "blue"};
  for (int c = 0; c < 3; ++c) {
    if (!rgb[c].present()) {
      LIMNER_THROW(path << ": element 'vertex' has no property '" << kColorNames[c]
                        << "' (a colored PLY needs red, green and blue)");
    }
  }
  const Field source_index = MakeField(s, s.Find({"source_index"}));
  const Field image_id = MakeField(s, s.Find({"image_id"}));
  const Field score = MakeField(s, s.Find({"score"}));

  ColoredCloud cloud;

  const size_t np = s.vertex().properties.size();
  const size_t stride = s.vertex().stride;
  const bool swap = s.swap();
  auto get = [&](const uint8_t* rec, const double* row, const Field& f) {
    if (rec == nullptr) return row[f.index];
    return swap ? LoadScalar<true>(rec + f.offset, f.type)
                : LoadScalar<false>(rec + f.offset, f.type);
  };
  uint64_t at = 0;
  for (;;) {
    const uint8_t* data = nullptr;
    const double* values = nullptr;
    const size_t k = s.binary() ? s.NextBinaryBlock(chunk_points, &data)
                                : s.NextAsciiBlock(chunk_points, &values);
    if (k == 0) break;
    cloud.positions.resize(k);
    cloud.rgb.resize(k);
    cloud.source_index.resize(k);
    cloud.image_id.resize(k);
    cloud.score.resize(k);
    for (size_t i = 0; i < k; ++i, ++at) {
      const uint8_t* rec = data ? data + i * stride : nullptr;
      const double* row = values ? values + i * np : nullptr;
      const Eigen::Vector3d p(get(rec, row, xyz[0]), get(rec, row, xyz[1]), get(rec, row, xyz[2]));
      if (!AllFinite(p)) {
        if (rec) {
          ThrowNonFiniteBinary(s, at, s.block_offset() + i * stride, xyz, p);
        }
        ThrowNonFiniteAscii(s, at, s.line_of_row(i), p);
      }
      cloud.positions[i] = p;
      for (int c = 0; c < 3; ++c) cloud.rgb[i][c] = ClampToByte(get(rec, row, rgb[c]));
      cloud.source_index[i] = source_index.present()
                                  ? static_cast<uint32_t>(get(rec, row, source_index))
                                  : static_cast<uint32_t>(at);
      cloud.image_id[i] =
          image_id.present() ? static_cast<int32_t>(get(rec, row, image_id)) : int32_t{-1};
      cloud.score[i] = score.present() ? static_cast<float>(get(rec, row, score)) : 0.0f;
    }
    consume(cloud);
  }
  return at;
}

uint64_t PlyVertexCount(const std::string& path) { return PlyVertexStream(path).vertex().count; }

ColoredCloud ReadColoredPly(const std::string& path) {
  ColoredCloud all;
  ReadColoredPlyChunks(path, size_t{1} << 20, [&](const ColoredCloud& chunk) {
    all.positions.insert(all.positions.end(), chunk.positions.begin(), chunk.positions.end());
    all.rgb.insert(all.rgb.end(), chunk.rgb.begin(), chunk.rgb.end());
    all.source_index.insert(all.source_index.end(), chunk.source_index.begin(),
                            chunk.source_index.end());
    all.image_id.insert(all.image_id.end(), chunk.image_id.begin(), chunk.image_id.end());
    all.score.insert(all.score.end(), chunk.score.begin(), chunk.score.end());
  });
  return all;
}

std::vector<double> ReadPlyProperty(const std::string& path, const std::string& name) {
  PlyVertexStream s(path);
  const Field field = MakeField(s, s.Find({name}));
  if (!field.present()) {
    LIMNER_THROW(path << ": element 'vertex' has no property '" << name << "'");
  }
  std::vector<double> values(s.vertex().count);
  const size_t np = s.vertex().properties.size();
  const size_t stride = s.vertex().stride;
  uint64_t at = 0;
  for (;;) {
    const uint8_t* data = nullptr;
    const double* rows = nullptr;
    const size_t k = s.binary() ? s.NextBinaryBlock(size_t{1} << 20, &data)
                                : s.NextAsciiBlock(size_t{1} << 20, &rows);
    if (k == 0) break;
    for (size_t i = 0; i < k; ++i, ++at) {
      if (data == nullptr) {
        values[at] = rows[i * np + field.index];
      } else if (s.swap()) {
        values[at] = LoadScalar<true>(data + i * stride + field.offset, field.type);
      } else {
        values[at] = LoadScalar<false>(data + i * stride + field.offset, field.type);
      }
    }
  }
  return values;
}

std::string ColoredPlyHeader(uint64_t n) {
  std::ostringstream out;
  out << "ply\nformat binary_little_endian 1.0\ncomment written by Limner\n"
      << "element vertex " << n << "\n"
      << "property double x\nproperty double y\nproperty double z\n"
      << "property uchar red\nproperty uchar green\nproperty uchar blue\n"
      << "property uint source_index\nproperty int image_id\nproperty float score\n"
      << "end_header\n";
  return out.str();
}

void WriteColoredPly(const std::string& path, const ColoredCloud& cloud) {
  const size_t n = cloud.size();
  LIMNER_CHECK(cloud.rgb.size() == n && cloud.source_index.size() == n &&
                   cloud.image_id.size() == n && cloud.score.size() == n,
               path << ": colored cloud attribute sizes disagree (positions " << n << ", rgb "
                    << cloud.rgb.size() << ", source_index " << cloud.source_index.size()
                    << ", image_id " << cloud.image_id.size() << ", score " << cloud.score.size()
                    << ")");
  AtomicFile file(path);
  std::ofstream& out = file.stream();
  out << ColoredPlyHeader(n);
  BlockWriter writer(&out);
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Vector3d& p = cloud.positions[i];
    if (!AllFinite(p)) {
      LIMNER_THROW(path << ": point " << i << " has a non-finite coordinate (" << p.x() << ", "
                        << p.y() << ", " << p.z() << ")");
    }
    writer.Put(p.x());
    writer.Put(p.y());
    writer.Put(p.z());
    writer.Put(cloud.rgb[i][0]);
    writer.Put(cloud.rgb[i][1]);
    writer.Put(cloud.rgb[i][2]);
    writer.Put(cloud.source_index[i]);
    writer.Put(cloud.image_id[i]);
    writer.Put(cloud.score[i]);
    writer.MaybeFlush();
  }
  writer.Flush();
  file.Commit();
}

PlyMapWriter::PlyMapWriter(const std::string& path, uint64_t point_count, bool has_intensity,
                           bool has_timestamp, bool double_precision)
    : path_(path),
      point_count_(point_count),
      has_intensity_(has_intensity),
      has_timestamp_(has_timestamp),
      double_precision_(double_precision),
      file_(std::make_unique<AtomicFile>(path)) {
  const char* coord = double_precision ? "double" : "float";
  std::ofstream& out = file_->stream();
  out << "ply\nformat binary_little_endian 1.0\ncomment written by Limner\n"
      << "element vertex " << point_count << "\n"
      << "property " << coord << " x\nproperty " << coord << " y\nproperty " << coord << " z\n";
  if (has_intensity) out << "property float intensity\n";
  if (has_timestamp) out << "property double timestamp\n";
  out << "end_header\n";
}

PlyMapWriter::~PlyMapWriter() = default;

void PlyMapWriter::Append(const PointCloud& chunk) {
  LIMNER_CHECK(file_ != nullptr, path_ << ": Append() after Commit()");
  const size_t n = chunk.size();
  LIMNER_CHECK(
      !has_intensity_ || chunk.intensity.size() == n,
      path_ << ": chunk has " << chunk.intensity.size() << " intensities for " << n << " points");
  LIMNER_CHECK(
      !has_timestamp_ || chunk.timestamp.size() == n,
      path_ << ": chunk has " << chunk.timestamp.size() << " timestamps for " << n << " points");
  LIMNER_CHECK(n <= point_count_ - appended_, path_ << ": appending " << n << " points after "
                                                    << appended_ << " exceeds the declared "
                                                    << point_count_);
  BlockWriter writer(&file_->stream());
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Vector3d& p = chunk.positions[i];
    if (!AllFinite(p)) {
      LIMNER_THROW(path_ << ": point " << appended_ + i << " has a non-finite coordinate (" << p.x()
                         << ", " << p.y() << ", " << p.z() << ")");
    }
    if (double_precision_) {
      writer.Put(p.x());
      writer.Put(p.y());
      writer.Put(p.z());
    } else {
      for (int a = 0; a < 3; ++a) {
        const float f = static_cast<float>(p[a]);
        if (!(std::abs(static_cast<double>(f) - p[a]) <= 1e-3)) {
          LIMNER_THROW(path_ << ": point " << appended_ + i << ": coordinate " << AxisName(a)
                             << " = " << p[a]
                             << " loses more than 1 mm as float; write the map with "
                                "double precision");
        }
        writer.Put(f);
      }
    }
    if (has_intensity_) writer.Put(chunk.intensity[i]);
    if (has_timestamp_) writer.Put(chunk.timestamp[i]);
    writer.MaybeFlush();
  }
  writer.Flush();
  appended_ += n;
}

void PlyMapWriter::Commit() {
  LIMNER_CHECK(file_ != nullptr, path_ << ": Commit() called twice");
  LIMNER_CHECK(appended_ == point_count_, path_ << ": " << appended_ << " points appended but "
                                                << point_count_ << " declared");
  file_->Commit();
  file_.reset();
}

void WritePointCloudPly(const std::string& path, const PointCloud& cloud, bool double_precision) {
  PlyMapWriter writer(path, cloud.size(), cloud.has_intensity(), !cloud.timestamp.empty(),
                      double_precision);
  writer.Append(cloud);
  writer.Commit();
}

}  // namespace limner
