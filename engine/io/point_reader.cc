#include "engine/io/point_reader.h"

#include <algorithm>
#include <cctype>
#include <filesystem>

#include "engine/core/check.h"
#include "engine/io/las_io.h"
#include "engine/io/pcd_io.h"
#include "engine/io/ply_io.h"

namespace limner {
namespace {

std::string Lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return s;
}

}  // namespace

MapFormat ParseMapFormat(const std::string& name) {
  const std::string lower = Lower(name);
  if (lower == "ply") return MapFormat::kPly;
  if (lower == "pcd") return MapFormat::kPcd;
  if (lower == "las") return MapFormat::kLas;
  if (lower == "laz") {
    LIMNER_THROW(
        "map format 'laz' is not supported: LAZ compressed data is not supported, "
        "decompress it to LAS first (e.g. laszip -i map.laz -o map.las)");
  }
  LIMNER_THROW("unknown map format '" << name << "' (expected ply, pcd or las)");
}

MapFormat MapFormatFromPath(const std::string& path) {
  std::string ext = std::filesystem::path(path).extension().string();
  if (!ext.empty() && ext[0] == '.') ext.erase(0, 1);
  const std::string lower = Lower(ext);
  if (lower == "ply") return MapFormat::kPly;
  if (lower == "pcd") return MapFormat::kPcd;
  if (lower == "las") return MapFormat::kLas;
  if (lower == "laz") {
    LIMNER_THROW(path << ": LAZ compressed data is not supported; decompress it to LAS first "
                         "(e.g. laszip -i map.laz -o map.las)");
  }
  LIMNER_THROW(path << ": unknown map file extension '" << ext
                    << "' (expected .ply, .pcd or .las)");
}

std::unique_ptr<PointReader> OpenPointReader(const std::string& path, MapFormat format) {
  switch (format) {
    case MapFormat::kPly:
      return OpenPlyReader(path);
    case MapFormat::kPcd:
      return OpenPcdReader(path);
    case MapFormat::kLas:
      return OpenLasReader(path);
  }
  LIMNER_THROW(path << ": invalid map format value " << static_cast<int>(format));
}

std::unique_ptr<PointReader> OpenPointReader(const std::string& path) {
  return OpenPointReader(path, MapFormatFromPath(path));
}

PointCloud ReadMap(const std::string& path, MapFormat format) {
  std::unique_ptr<PointReader> reader = OpenPointReader(path, format);
  const MapHeader& header = reader->header();
  PointCloud cloud;
  cloud.reserve(header.point_count, header.has_intensity, header.has_timestamp);
  // Bounded chunks keep the readers' per-call work (and the PCD slice copy)
  // predictable; the readers block their I/O internally anyway.
  constexpr size_t kChunk = size_t{1} << 22;
  while (reader->ReadChunk(kChunk, &cloud) > 0) {
  }
  LIMNER_CHECK(cloud.size() == header.point_count, path << ": read " << cloud.size()
                                                        << " points but the header declares "
                                                        << header.point_count);
  return cloud;
}

PointCloud ReadMap(const std::string& path) { return ReadMap(path, MapFormatFromPath(path)); }

}  // namespace limner
