// A 5x7 block-letter font (A-Z, 0-9, space and a few signs) for the
// lettering on synthetic shop signs, road signs and number plates.
#pragma once

namespace limner::synth {

constexpr int kGlyphCols = 5;
constexpr int kGlyphRows = 7;

// True when the cell (col, row) of character c is inked; row 0 is the top.
// Unknown characters are blank.
bool GlyphInk(char c, int col, int row);

}  // namespace limner::synth
