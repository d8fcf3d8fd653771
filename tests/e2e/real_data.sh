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

# ours1 from its coarse start (the reference rotated 3/3/3 deg) with
# refinement on: its edge stages are refused and the road-structure
# fallback places it, through the same CLI and store as every session.
# Measured: 0.340 deg, reprojection error 22.2 px.
B="$LIMNER_ROOT/tests/data/opencalib/ours1"
"$L" colorize "$B" --out "$OUT/ours1_refined.ply" --report "$OUT/ours1_refined.json" \
  2>"$OUT/ours1_refined.log"
grep "image 1/1" "$OUT/ours1_refined.log"
check "ours1: the progress line names the road fallback" \
  "$(grep -c 'refined (road fallback)' "$OUT/ours1_refined.log") == 1"
check "ours1: report says method road" \
  "'$(json "$OUT/ours1_refined.json" "j['images'][0]['alignment']['method']")' == 'road'"
deg=$(python3 "$(dirname "$0")/pose_errors.py" "$B" "$OUT/ours1_refined.json" |
  python3 -c "import json, sys; print(json.load(sys.stdin)['frame.jpg']['deg'])")
check "ours1: refined pose $deg deg from the reference <= 0.5" "$deg <= 0.5"
px=$(json "$OUT/ours1_refined.json" "j['images'][0]['reprojection_error_px']")
check "ours1: a road pose reports an error of at least 10 px ($px)" "$px >= 10"
