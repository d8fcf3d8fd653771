#!/usr/bin/env bash
# The joint photometric step on a map without LiDAR intensity (scanners or
# SLAM exports that drop it): the default synthetic bundle written with
# `synth --no-intensity`. With depth edges alone the images' own alignment
# accepts only a few frames (measured 3 of 40, two of them 0.5 deg / 28 cm
# and 1.1 deg off), too few to trust as anchors, so every image moves in one
# solve (joint.hold_refined_fraction). Asserts, against --no-joint on the
# same store:
#   - the step ran with every image moving;
#   - it places most frames (measured 33; 34 of 40 refined in all, up from 3);
#   - every frame it placed is within 0.3 deg / 4 cm (measured <= 0.22 deg,
#     <= 3.0 cm) and the median over all 40 frames drops below 0.15 deg
#     (measured 1.26 -> 0.079 deg);
#   - the color error of the whole map falls to below 0.6 x (measured
#     25.5 -> 11.9, 0.47 x).
source "$(dirname "$0")/lib.sh"
OUT="$LIMNER_TEST_OUT/joint_nointensity"
rm -rf "$OUT" && mkdir -p "$OUT"
L="$LIMNER_BIN/limner"
B="$OUT/bundle"

"$L" synth --out "$B" --no-intensity --quiet
check "map.ply has no intensity" "$(grep -ac 'property float intensity' "$B/map.ply" || true) == 0"
"$L" colorize "$B" --out "$OUT/nojoint.ply" --report "$OUT/nojoint.json" --data "$OUT/data" \
  --no-joint --quiet
"$L" colorize "$B" --out "$OUT/joint.ply" --report "$OUT/joint.json" --data "$OUT/data" \
  2>"$OUT/joint.log"
grep "joint photometric" "$OUT/joint.log"
check "the step ran with every image moving" "$(grep -c 'every image moving' "$OUT/joint.log") == 1"
for r in nojoint joint; do
  "$L" eval "$B" "$OUT/$r.ply" --report "$OUT/$r.json" >"$OUT/$r.eval.json"
done

E="$(dirname "$0")/pose_errors.py"
python3 "$E" "$B" "$OUT/nojoint.json" >"$OUT/nojoint.errors.json"
python3 "$E" "$B" "$OUT/joint.json" >"$OUT/joint.errors.json"
python3 - "$OUT" <<'PY' >"$OUT/figures.json"
import json, sys
out = sys.argv[1]
a = list(json.load(open(f"{out}/nojoint.errors.json")).values())
b = list(json.load(open(f"{out}/joint.errors.json")).values())
def median(v):
    v = sorted(v)
    return (v[len(v) // 2] + v[(len(v) - 1) // 2]) / 2
placed = [r for r in b if r["placed"]]
print(json.dumps({
    "refined_before": sum(r["status"] == "refined" for r in a),
    "refined_after": sum(r["status"] == "refined" for r in b),
    "placed": len(placed),
    "placed_max_deg": max([r["deg"] for r in placed], default=0),
    "placed_max_m": max([r["m"] for r in placed], default=0),
    "median_deg_before": median([r["deg"] for r in a]),
    "median_deg_after": median([r["deg"] for r in b])}))
PY
cat "$OUT/figures.json"
f() { json "$OUT/figures.json" "j['$1']"; }
check "own alignment refines few frames ($(f refined_before) <= 10)" "$(f refined_before) <= 10"
check "the step places >= 28 frames ($(f placed))" "$(f placed) >= 28"
check "frames it placed within 0.3 deg ($(f placed_max_deg))" "$(f placed_max_deg) <= 0.3"
check "frames it placed within 4 cm ($(f placed_max_m))" "$(f placed_max_m) <= 0.04"
check "median rotation error $(f median_deg_after) <= 0.15 deg" "$(f median_deg_after) <= 0.15"
e0=$(json "$OUT/nojoint.eval.json" "j['color_error']['overall']")
e1=$(json "$OUT/joint.eval.json" "j['color_error']['overall']")
echo "color error: --no-joint $e0, joint $e1"
check "joint step cuts the color error below 0.6 x ($e1 vs $e0)" "$e1 < 0.6 * $e0"
