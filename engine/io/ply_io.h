// PLY reading (ascii, binary_little_endian, binary_big_endian; any scalar
// property types) and writing of the SPEC's colored output and of plain maps.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "engine/core/point_cloud.h"
#include "engine/io/point_reader.h"

namespace limner {

class AtomicFile;

// Streams the `vertex` element of a PLY map: x, y, z (float or double) are
// required; intensity is taken from `intensity`, `reflectivity` or
// `scalar_intensity`, the timestamp from `timestamp`, `time`, `t` or
// `gps_time` (first match, any scalar type). Other vertex properties and
// other elements (before or after `vertex`, with list properties) are skipped.
// Binary data is read in blocks of a few MB; ascii data one vertex per line.
std::unique_ptr<PointReader> OpenPlyReader(const std::string& path);

// Reads a colored.ply as written by WriteColoredPly (or any PLY with x y z,
// red green blue and optionally source_index, image_id, score; missing
// source_index means row order, missing image_id means -1, missing score 0).
// Colors of a type other than uchar are clamped to 0..255.
ColoredCloud ReadColoredPly(const std::string& path);
// The vertex count from the header alone.
uint64_t PlyVertexCount(const std::string& path);
// The same, a chunk of at most chunk_points rows at a time (exports of maps
// larger than memory); returns the number of rows.
uint64_t ReadColoredPlyChunks(const std::string& path, size_t chunk_points,
                              const std::function<void(const ColoredCloud&)>& consume);

// One property of the `vertex` element as doubles, in row order (e.g. extra
// columns of a ground-truth PLY). Throws naming the file when it is missing.
std::vector<double> ReadPlyProperty(const std::string& path, const std::string& name);

// binary_little_endian: double x,y,z; uchar red,green,blue; uint source_index;
// int image_id; float score. Written to a temporary file then renamed, so a
// failure never leaves a half-written file at path.
void WriteColoredPly(const std::string& path, const ColoredCloud& cloud);
// The header WriteColoredPly writes for n points; each record after it is
// kColoredPlyRecordBytes: x y z (double), r g b, source_index, image_id, score.
std::string ColoredPlyHeader(uint64_t n);
constexpr size_t kColoredPlyRecordBytes = 3 * 8 + 3 + 4 + 4 + 4;

// Streaming writer for plain maps (the synthetic generator's map.ply; maps can
// have 100M+ points, so they need not be in memory at once). Writes
// binary_little_endian `float x, y, z` (`double` when double_precision), then
// `float intensity` when has_intensity and `double timestamp` when
// has_timestamp. Everything goes to a temporary file that Commit() renames
// into place; a writer destroyed without Commit() leaves nothing behind.
//
// Float output never loses precision silently: Append() throws (naming the
// point) when rounding a coordinate to float moves it by more than 1 mm, e.g.
// UTM-sized coordinates; use double_precision for those. Non-finite
// coordinates are rejected too.
class PlyMapWriter {
 public:
  PlyMapWriter(const std::string& path, uint64_t point_count, bool has_intensity,
               bool has_timestamp, bool double_precision = false);
  ~PlyMapWriter();
  PlyMapWriter(const PlyMapWriter&) = delete;
  PlyMapWriter& operator=(const PlyMapWriter&) = delete;

  // Appends all points of chunk; chunk.intensity / chunk.timestamp must have
  // chunk.size() entries when the writer was declared with them (they are
  // ignored otherwise). Throws when more points than declared are appended.
  void Append(const PointCloud& chunk);
  // Throws unless exactly point_count points were appended; then renames.
  void Commit();

  uint64_t appended() const { return appended_; }

 private:
  std::string path_;
  uint64_t point_count_;
  bool has_intensity_;
  bool has_timestamp_;
  bool double_precision_;
  uint64_t appended_ = 0;
  std::unique_ptr<AtomicFile> file_;
};

// Whole-cloud convenience over PlyMapWriter; intensity / timestamp are written
// when the cloud has them (non-empty).
void WritePointCloudPly(const std::string& path, const PointCloud& cloud,
                        bool double_precision = false);

}  // namespace limner
