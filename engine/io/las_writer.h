// LAS 1.4 writer for colored maps: point format 7 (XYZ, RGB) with the
// Limner fields source_index, image_id and score as Extra Bytes, so GIS
// tools show the colors and scripts still find each point's provenance.
// Hand-written: Debian 12 packages no LAS library.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <string>

#include "engine/core/point_cloud.h"

namespace limner {

// Coordinates are stored at 1 mm (scale 0.001) with the offset at the
// minimum corner, so UTM-sized maps keep millimetres. Throws when the extent
// exceeds what 32-bit scaled integers hold (about 2,147 km). Written to a
// temporary file and renamed.
void WriteColoredLas(const std::string& path, const ColoredCloud& cloud);

// The streaming form: the point count and bounds up front, then chunks.
// Commit checks the count and renames the temporary into place; a writer
// destroyed without Commit leaves nothing at path.
class ColoredLasWriter {
 public:
  ColoredLasWriter(const std::string& path, uint64_t point_count, const Eigen::Vector3d& lo,
                   const Eigen::Vector3d& hi);
  ~ColoredLasWriter();
  void Append(const ColoredCloud& chunk);
  void Commit();

 private:
  struct Impl;
  std::string path_;
  std::unique_ptr<Impl> impl_;
};

// A colored PLY (ReadColoredPly's input) to LAS in bounded memory.
void ConvertColoredPlyToLas(const std::string& ply_path, const std::string& las_path);

}  // namespace limner
