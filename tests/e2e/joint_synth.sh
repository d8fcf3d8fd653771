#!/usr/bin/env bash
# The joint photometric step through `limner colorize` (tile store, spills,
# recoloring, resume): the default synthetic bundle with 4 underexposed
# frames (gain 0.15: an exposure that lagged a swing away from the sky).
# Too little contrast is left for their own alignment, which finds too few
# edges and keeps them coarse; the joint step aligns them to the colors of
# the refined frames they overlap (an affine exposure per image is part of
# its model). Asserts, against --no-joint on the same store:
#   - without the step the dark frames stay coarse or are placed by the
#     road fallback (which the step does not hold), with it each one is
#     refined to <= 0.2 deg / 3 cm (measured 0.011-0.051 deg, <= 1 cm);
#   - no other frame's pose changes (they hold);
#   - the color error is lower with the step;
#   - a rerun on the same --data resumes the step's recolored spills and
#     writes the same colored.ply byte for byte;
#   - with --joint-max-images 8 the step runs in several solves, each
#     holding at most 8 grays, and places the dark frames as well.
source "$(dirname "$0")/lib.sh"
OUT="$LIMNER_TEST_OUT/joint_synth"
rm -rf "$OUT" && mkdir -p "$OUT"
L="$LIMNER_BIN/limner"

"$L" synth --out "$OUT/bundle" --underexposed-images 4 --quiet
B="$OUT/bundle"
"$L" colorize "$B" --out "$OUT/nojoint.ply" --report "$OUT/nojoint.json" --data "$OUT/data" \
  --no-joint --quiet
"$L" colorize "$B" --out "$OUT/joint.ply" --report "$OUT/joint.json" --data "$OUT/data" \
  2>"$OUT/joint.log"
grep "joint photometric" "$OUT/joint.log"
for r in nojoint joint; do
  "$L" eval "$B" "$OUT/$r.ply" --report "$OUT/$r.json" >"$OUT/$r.eval.json"
done

# Per-image rotation / translation error against the reference, as JSON.
errors() { python3 "$(dirname "$0")/pose_errors.py" "$B" "$1"; }
errors "$OUT/nojoint.json" >"$OUT/nojoint.errors.json"
errors "$OUT/joint.json" >"$OUT/joint.errors.json"
BLURRED=$(tr '\n' ' ' <"$B/ground_truth/underexposed.txt")
for name in $BLURRED; do
  before=$(json "$OUT/nojoint.errors.json" "j['$name']['status']")
  st=$(json "$OUT/joint.errors.json" "j['$name']['status']")
  deg=$(json "$OUT/joint.errors.json" "j['$name']['deg']")
  m=$(json "$OUT/joint.errors.json" "j['$name']['m']")
  echo "$name: own alignment $before; with the joint step $st, $deg deg, $m m"
  # Its own alignment refuses it; the road fallback may place it (paint
  # and poles survive the dark exposure), but such a pose does not hold:
  # it moves in the joint step like a coarse one.
  method=$(json "$OUT/nojoint.json" \
    "[i for i in j['images'] if i['name'] == '$name'][0]['alignment']['method']")
  # Since the multi-start agreement guard (issue 17) a dark frame may also be
  # placed by its own edges (measured: img_0022 at 0.067 deg, 0.6 cm, its
  # edges 0.05 on image edges, agreed by 4 starts): then it holds, and the
  # joint step's figures are its own.
  own=$(json "$OUT/nojoint.errors.json" "j['$name']['deg']")
  held=$(python3 -c "print('$before' == 'refined' and '$method' == 'edges')")
  check "$name not held by its own alignment, or held within 0.2 deg ($before, method '$method', $own deg)" \
    "'$before' == 'coarse' or '$method' == 'road' or $own <= 0.2"
  check "$name refined by the joint step" "'$st' == 'refined'"
  check "$name rotation error $deg <= 0.2 deg" "$deg <= 0.2"
  check "$name translation error $m <= 0.03 m" "$m <= 0.03"
  named=$(json "$OUT/joint.json" \
    "'joint photometric' in [i for i in j['images'] if i['name'] == '$name'][0].get('message', '')")
  check "$name's message names the joint step (unless its own alignment holds it)" \
    "$named or $held"
done
check "the other images hold their poses" "$(python3 - "$OUT" "$BLURRED" <<'PY'
import json, sys
a = json.load(open(f"{sys.argv[1]}/nojoint.errors.json"))
b = json.load(open(f"{sys.argv[1]}/joint.errors.json"))
print(all(a[n]["T"] == b[n]["T"] for n in a if n not in sys.argv[2].split()))
PY
)"
e0=$(json "$OUT/nojoint.eval.json" "j['color_error']['overall']")
e1=$(json "$OUT/joint.eval.json" "j['color_error']['overall']")
echo "color error: --no-joint $e0, joint $e1"
check "joint step lowers the color error ($e1 < $e0)" "$e1 < $e0"

# Resume: the recolored spills are kept and reused, the output is the same.
"$L" colorize "$B" --out "$OUT/again.ply" --data "$OUT/data" 2>"$OUT/again.log"
grep "joint photometric" "$OUT/again.log"
# As many resumed as the step recolored (3 or 4: a dark frame its own
# alignment holds is not recolored).
moved=$(json "$OUT/joint.json" "sum('joint photometric' in i.get('message', '') for i in j['images'])")
check "rerun resumes the $moved recolored images" \
  "$(grep -c "(0 recolored, $moved resumed)" "$OUT/again.log") == 1"
check "rerun writes the same colored.ply" "$(cmp -s "$OUT/joint.ply" "$OUT/again.ply" && echo 1 || echo 0) == 1"

# The same step in batches: at most 8 images' grays held per solve (the
# session has 40), on the same store (the image jobs are resumed).
"$L" colorize "$B" --out "$OUT/batched.ply" --report "$OUT/batched.json" --data "$OUT/data" \
  --joint-max-images 8 2>"$OUT/batched.log"
grep "joint photometric" "$OUT/batched.log"
batches=$(sed -n 's/.* \([0-9]*\) batch(es) of <= \([0-9]*\) images.*/\1 \2/p' "$OUT/batched.log")
check "batched: more than one solve, each of <= 8 images ($batches)" \
  "${batches% *} >= 2 and ${batches#* } <= 8"
errors "$OUT/batched.json" >"$OUT/batched.errors.json"
for name in $BLURRED; do
  st=$(json "$OUT/batched.errors.json" "j['$name']['status']")
  deg=$(json "$OUT/batched.errors.json" "j['$name']['deg']")
  m=$(json "$OUT/batched.errors.json" "j['$name']['m']")
  echo "$name in batches: $st, $deg deg, $m m"
  check "$name refined in batches to $deg <= 0.2 deg, $m <= 0.03 m" \
    "'$st' == 'refined' and $deg <= 0.2 and $m <= 0.03"
done
"$L" eval "$B" "$OUT/batched.ply" --report "$OUT/batched.json" >"$OUT/batched.eval.json"
e2=$(json "$OUT/batched.eval.json" "j['color_error']['overall']")
echo "color error in batches: $e2 (one solve $e1)"
check "batched color error $e2 within 2 % of one solve's $e1" "$e2 <= 1.02 * $e1"
