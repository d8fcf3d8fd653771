// PCD v0.7 map reading (ascii, binary, binary_compressed) through PCL, with
// our own header validation first so malformed files give clear errors.
#pragma once

#include <memory>
#include <string>

#include "engine/io/point_reader.h"

namespace limner {

// x, y, z must be F4 or F8 fields (COUNT 1). Intensity comes from a field
// named `intensity`, `reflectivity` or `scalar_intensity` (any numeric type),
// the timestamp from `timestamp`, `time`, `t` or `gps_time`. Other fields
// (`ring`, `normal_x`, …) are ignored.
//
// PCL has no streaming PCD reader: the whole file is loaded when the reader
// is opened and ReadChunk() hands out slices of it.
std::unique_ptr<PointReader> OpenPcdReader(const std::string& path);

}  // namespace limner
