// LAS 1.0–1.4 map reading (uncompressed), point data formats 0–10 (the SPEC
// requires 0–3 and 6–8; 4, 5, 9 and 10 differ only by waveform fields, which
// are skipped). Hand-written: Debian 12 packages no LAS library.
#pragma once

#include <memory>
#include <string>

#include "engine/io/point_reader.h"

namespace limner {

// Streams point records in blocks: X, Y, Z scaled and offset to doubles,
// intensity (always present in LAS) and GPS time for the formats that have it.
// Records longer than the format's standard size (extra bytes) are honoured.
// LAZ (compressed) files are rejected with a clear error.
std::unique_ptr<PointReader> OpenLasReader(const std::string& path);

}  // namespace limner
