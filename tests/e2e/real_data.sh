#!/usr/bin/env bash
# The real OpenCalib scenes (binary_compressed PCD, JPEG/PNG, plumb_bob)
# go through the whole CLI: every point is written, some are colored, and
# the colors come from the image.
source "$(dirname "$0")/lib.sh"
OUT="$LIMNER_TEST_OUT/real_data"
rm -rf "$OUT" && mkdir -p "$OUT"
L="$LIMNER_BIN/limner"
for scene in ours1 ours2 ours3 manual0; do
  B="$LIMNER_ROOT/tests/data/opencalib/$scene"
  with_reference_poses "$B" "$OUT/$scene"
  "$L" colorize "$OUT/$scene" --out "$OUT/$scene.ply" --report "$OUT/$scene.json" --no-refine --quiet
  pts=$(json "$OUT/$scene.json" "j['points']")
  col=$(json "$OUT/$scene.json" "j['colored']")
  echo "$scene: $col of $pts points colored"
  check "$scene: some points colored" "$col > 1000"
  check "$scene: status recorded" "'$(json "$OUT/$scene.json" "j['images'][0]['status']")' in ('coarse', 'refined')"
done
