// Procedural layout of the synthetic street (world frame, z up, metres, the
// path runs along +x from x = 0 to x = path_length at y ~ 0): facades on both
// sides with signs, checker panels and balconies, buildings closing the
// street ends and the alleys, poles with road signs, trees and parked cars
// between the path and the facades.
#pragma once

#include <cstdint>

#include "engine/synth/synth_scene.h"

namespace limner::synth {

// Deterministic for (path_length, seed); the returned scene is indexed.
Scene BuildStreetScene(double path_length, uint64_t seed);

}  // namespace limner::synth
