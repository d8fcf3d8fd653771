#!/usr/bin/env bash
# End to end on the default synthetic bundle (the README's figures):
#  1. with its reference poses: coverage >= 95 %, color error <= 6, and the
#     reliability merge beats both first and mean;
#  2. with its coarse poses and refinement (the default): >= 95 % of images
#     refined, median pose errors within the issue's bounds, and colors
#     within 1.25x of the reference-pose colors;
#  3. the same under --no-refine, for the table beside it.
# Every figure lands in $OUT/figures.json for the README.
source "$(dirname "$0")/lib.sh"
OUT="$LIMNER_TEST_OUT/synth_default"
rm -rf "$OUT" && mkdir -p "$OUT"
L="$LIMNER_BIN/limner"

"$L" synth --out "$OUT/bundle" --quiet
with_reference_poses "$OUT/bundle" "$OUT/ref"

# run NAME BUNDLE ARGS...: colorize + eval, prints one line of figures.
run() {
  local name="$1" bundle="$2"
  shift 2
  "$L" colorize "$bundle" --out "$OUT/$name.ply" --report "$OUT/$name.json" --quiet "$@"
  "$L" eval "$bundle" "$OUT/$name.ply" --report "$OUT/$name.json" >"$OUT/$name.eval.json"
  json "$OUT/$name.eval.json" "'$name: error %.3f coverage %.4f rot %.3f deg trans %.2f cm disp %.3f px' % (j['color_error']['overall'], j['coverage'], j['poses']['median_rotation_error_deg'], j['poses']['median_translation_error_cm'], j['poses']['median_reprojection_displacement_px'])"
}
for mode in reliability first mean; do
  run "ref_$mode" "$OUT/ref" --merge "$mode" --no-refine
  run "coarse_$mode" "$OUT/bundle" --merge "$mode" --no-refine
done
run refined_reliability "$OUT/bundle"

err() { json "$OUT/$1.eval.json" "j['color_error']['overall']"; }
cov=$(json "$OUT/ref_reliability.eval.json" "j['coverage']")
rel=$(err ref_reliability)
check "coverage $cov >= 0.95" "$cov >= 0.95"
check "reliability color error $rel <= 6" "$rel <= 6"
check "reliability $rel < first $(err ref_first)" "$rel < $(err ref_first)"
check "reliability $rel < mean $(err ref_mean)" "$rel < $(err ref_mean)"
check "report has 40 images" "$(json "$OUT/ref_reliability.json" "len(j['images'])") == 40"
check "report fields" "$(json "$OUT/ref_reliability.json" "all(k in j['images'][0] for k in ['name','camera','status','T_world_camera','T_world_camera_coarse','reprojection_error_px','points_colored','time_ms'])")"
check "report points == map points" "$(json "$OUT/ref_reliability.json" "j['points']") == $(json "$OUT/ref_reliability.eval.json" "j['points']")"

R="$OUT/refined_reliability"
refined=$(json "$R.json" "sum(im['status'] == 'refined' for im in j['images']) / len(j['images'])")
rot=$(json "$R.eval.json" "j['poses']['median_rotation_error_deg']")
trans=$(json "$R.eval.json" "j['poses']['median_translation_error_cm']")
disp=$(json "$R.eval.json" "j['poses']['median_reprojection_displacement_px']")
check "refined fraction $refined >= 0.95" "$refined >= 0.95"
check "median rotation error $rot <= 0.1 deg" "$rot <= 0.1"
check "median translation error $trans <= 2 cm" "$trans <= 2.0"
check "median reprojection displacement $disp <= 0.5 px" "$disp <= 0.5"
check "refined color error $(err refined_reliability) <= 1.25 x reference $rel" \
  "$(err refined_reliability) <= 1.25 * $rel"
check "refined beats coarse: $(err refined_reliability) < $(err coarse_reliability)" \
  "$(err refined_reliability) < $(err coarse_reliability)"
check "every image has alignment diagnostics" \
  "$(json "$R.json" "all('alignment' in im and 'reason' in im['alignment'] for im in j['images'])")"
check "rejected images carry a reason and a large error" \
  "$(json "$R.json" "all(im['alignment']['reason'] and im['reprojection_error_px'] >= 10 for im in j['images'] if im['status'] != 'refined')")"

python3 - "$OUT" <<'PY' >"$OUT/figures.json"
import json, sys
out = sys.argv[1]
fig = {}
for name in ["ref_reliability", "ref_first", "ref_mean", "coarse_reliability", "coarse_first",
             "coarse_mean", "refined_reliability"]:
    e = json.load(open(f"{out}/{name}.eval.json"))
    r = json.load(open(f"{out}/{name}.json"))
    fig[name] = {"color_error": e["color_error"]["overall"], "coverage": e["coverage"],
                 "median_rotation_error_deg": e["poses"]["median_rotation_error_deg"],
                 "median_translation_error_cm": e["poses"]["median_translation_error_cm"],
                 "median_reprojection_displacement_px": e["poses"]["median_reprojection_displacement_px"],
                 "refined": sum(im["status"] == "refined" for im in r["images"]),
                 "images": len(r["images"]), "seconds": r["timings_ms"]["images"] / 1000}
print(json.dumps(fig, indent=2))
PY
cat "$OUT/figures.json"
