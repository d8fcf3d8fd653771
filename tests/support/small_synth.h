// A small synthetic bundle (640x512 images) for tests that need real
// rendered images and a map; synth takes seconds, so suites make one in
// SetUpTestSuite and share it.
#pragma once

#include <cstdint>
#include <string>

#include "engine/synth/synth.h"

namespace limner::testing {

inline void WriteSmallSynthBundle(const std::string& dir, uint64_t points, int images,
                                  double path_length_m) {
  synth::SynthOptions so;
  so.points = points;
  so.images = images;
  so.path_length_m = path_length_m;
  so.width = 640;
  so.height = 512;
  so.progress = false;
  synth::WriteSynthBundle(dir, so);
}

}  // namespace limner::testing
