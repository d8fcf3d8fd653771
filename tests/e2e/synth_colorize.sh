#!/usr/bin/env bash
# End to end on a small synthetic bundle with reference poses: coverage and
# color error within bounds, and the reliability merge beats first and mean.
source "$(dirname "$0")/lib.sh"
OUT="$LIMNER_TEST_OUT/synth_colorize"
rm -rf "$OUT" && mkdir -p "$OUT"
L="$LIMNER_BIN/limner"

"$L" synth --out "$OUT/bundle" --seed 11 --points 400000 --images 16 --quiet
with_reference_poses "$OUT/bundle" "$OUT/ref"
for mode in reliability first mean; do
  "$L" colorize "$OUT/ref" --out "$OUT/$mode.ply" --report "$OUT/$mode.json" --merge "$mode" \
    --no-refine --quiet
  "$L" eval "$OUT/ref" "$OUT/$mode.ply" --report "$OUT/$mode.json" >"$OUT/$mode.eval.json"
  echo "$mode: error $(json "$OUT/$mode.eval.json" "j['color_error']['overall']")" \
    "coverage $(json "$OUT/$mode.eval.json" "j['coverage']")"
done
cov=$(json "$OUT/reliability.eval.json" "j['coverage']")
rel=$(json "$OUT/reliability.eval.json" "j['color_error']['overall']")
first=$(json "$OUT/first.eval.json" "j['color_error']['overall']")
mean=$(json "$OUT/mean.eval.json" "j['color_error']['overall']")
check "coverage $cov >= 0.95" "$cov >= 0.95"
check "reliability color error $rel <= 6" "$rel <= 6"
check "reliability $rel < first $first" "$rel < $first"
check "reliability $rel < mean $mean" "$rel < $mean"
# The report lists every image with the SPEC's fields.
check "report has 16 images" "$(json "$OUT/reliability.json" "len(j['images'])") == 16"
check "report fields" "$(json "$OUT/reliability.json" "all(k in j['images'][0] for k in ['name','camera','status','T_world_camera','T_world_camera_coarse','reprojection_error_px','points_colored','time_ms'])")"
check "report points == map points" "$(json "$OUT/reliability.json" "j['points']") == $(json "$OUT/reliability.eval.json" "j['points']")"
