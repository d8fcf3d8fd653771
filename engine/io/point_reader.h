// Streaming map readers (PDAL-style stage: open, read header, read chunks).
// The batch path ReadMap() sits on top of the same readers so both paths
// share parsing and validation.
#pragma once

#include <cstdint>
#include <memory>
#include <string>

#include "engine/core/point_cloud.h"

namespace limner {

enum class MapFormat { kPly, kPcd, kLas };

// "ply" / "pcd" / "las" (case-insensitive); throws on anything else.
MapFormat ParseMapFormat(const std::string& name);
// From the file extension; throws naming the file when it is unknown.
MapFormat MapFormatFromPath(const std::string& path);

struct MapHeader {
  uint64_t point_count = 0;
  bool has_intensity = false;
  bool has_timestamp = false;
};

class PointReader {
 public:
  virtual ~PointReader() = default;
  virtual const MapHeader& header() const = 0;
  // Appends up to max_points points to out (which is not cleared). Returns
  // the number appended; 0 at the end. Throws limner::Error naming the file
  // and the byte offset / line / field of any malformed data (truncation,
  // NaN or infinite coordinates, counts that disagree with the header).
  virtual size_t ReadChunk(size_t max_points, PointCloud* out) = 0;
};

std::unique_ptr<PointReader> OpenPointReader(const std::string& path, MapFormat format);
std::unique_ptr<PointReader> OpenPointReader(const std::string& path);  // format from extension

// Batch path: the whole map in memory.
PointCloud ReadMap(const std::string& path);
PointCloud ReadMap(const std::string& path, MapFormat format);

}  // namespace limner
