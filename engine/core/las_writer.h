// LAS 1.4 writer for colored maps: point format 7 (XYZ, RGB) with the
// Limner fields source_index, image_id and score as Extra Bytes, so GIS
// tools show the colors and scripts still find each point's provenance.
// Hand-written: Debian 12 packages no LAS library.
#pragma once

#include <string>

#include "engine/core/point_cloud.h"

namespace limner {

// Coordinates are stored at 1 mm (scale 0.001) with the offset at the
// minimum corner, so UTM-sized maps keep millimetres. Throws when the extent
// exceeds what 32-bit scaled integers hold (about 2,147 km). Written to a
// temporary file and renamed.
void WriteColoredLas(const std::string& path, const ColoredCloud& cloud);

}  // namespace limner
