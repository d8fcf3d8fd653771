#!/usr/bin/env bash
# `limner colorize` on the tile store, on the default synthetic bundle:
#  1. --data DIR against the engine's in-memory reference (--in-memory):
#     the same colored set and color error / coverage within tight bounds;
#  2. kill -9 in the middle of the image jobs, rerun with the same --data:
#     it resumes (fewer images computed) and its colored.ply equals the
#     uninterrupted run's, byte for byte;
#  3. a rerun on a finished DIR recomputes no image; without --data no
#     temporary store is left behind.
# Figures land in $OUT/figures.json.
source "$(dirname "$0")/lib.sh"
OUT="$LIMNER_TEST_OUT/store_colorize"
rm -rf "$OUT" && mkdir -p "$OUT"
L="$LIMNER_BIN/limner"

"$L" synth --out "$OUT/bundle" --quiet

"$L" colorize "$OUT/bundle" --out "$OUT/store.ply" --report "$OUT/store.json" --data "$OUT/data1" \
  2>"$OUT/store.log"
"$L" colorize "$OUT/bundle" --out "$OUT/mem.ply" --report "$OUT/mem.json" --in-memory --quiet
for n in store mem; do
  "$L" eval "$OUT/bundle" "$OUT/$n.ply" --report "$OUT/$n.json" >"$OUT/$n.eval.json"
done
e() { json "$OUT/$1.eval.json" "$2"; }
es=$(e store "j['color_error']['overall']")
em=$(e mem "j['color_error']['overall']")
cs=$(e store "j['colored']")
cm=$(e mem "j['colored']")
echo "store: error $es colored $cs coverage $(e store "j['coverage']"); in memory: error $em colored $cm coverage $(e mem "j['coverage']")"
check "store color error $es within 0.1 of in-memory $em" "abs($es - $em) <= 0.1"
check "store colored $cs within 0.1 % of in-memory $cm" "abs($cs - $cm) <= 0.001 * $cm"
check "store coverage within 0.001 of in-memory" \
  "abs($(e store "j['coverage']") - $(e mem "j['coverage']")) <= 0.001"
check "every image refined on the store path too" \
  "$(json "$OUT/store.json" "sum(im['status'] == 'refined' for im in j['images'])") >= 38"
grep -q "image jobs computed, 0 resumed" "$OUT/store.log" || fail "first run did not compute every job"

# Kill -9 once a few image jobs have finished (their spill files exist).
"$L" colorize "$OUT/bundle" --out "$OUT/killed.ply" --data "$OUT/data2" 2>"$OUT/killed.log" &
pid=$!
for _ in $(seq 1 3000); do
  done_jobs=$( (ls "$OUT"/data2/runs/*/img-*.cand 2>/dev/null || true) | wc -l)
  [ "$done_jobs" -ge 10 ] && break
  kill -0 "$pid" 2>/dev/null || break
  sleep 0.2
done
kill -9 "$pid" 2>/dev/null || fail "the run ended before it could be killed ($done_jobs jobs done)"
wait "$pid" 2>/dev/null || true
[ -e "$OUT/killed.ply" ] && fail "a killed run left colored.ply behind"
echo "killed after $(grep -c ': image ' "$OUT/killed.log") image jobs"
"$L" colorize "$OUT/bundle" --out "$OUT/resumed.ply" --data "$OUT/data2" 2>"$OUT/resumed.log"
summary=$(grep "image jobs computed" "$OUT/resumed.log")
echo "rerun: $summary"
computed=$(echo "$summary" | sed -E 's/.*colorize: ([0-9]+) of ([0-9]+) image jobs computed, ([0-9]+) resumed.*/\1/')
resumed=$(echo "$summary" | sed -E 's/.*colorize: ([0-9]+) of ([0-9]+) image jobs computed, ([0-9]+) resumed.*/\3/')
check "rerun resumed $resumed >= 10 jobs" "$resumed >= 10"
check "rerun computed $computed < 40 jobs" "$computed < 40 and $computed + $resumed == 40"
cmp "$OUT/resumed.ply" "$OUT/store.ply" || fail "resumed colored.ply differs from the uninterrupted run"
echo "ok: resumed colored.ply equals the uninterrupted run (cmp)"

# A finished store: nothing to recompute, same output.
"$L" colorize "$OUT/bundle" --out "$OUT/again.ply" --data "$OUT/data1" 2>"$OUT/again.log"
grep -q "0 of 40 image jobs computed, 40 resumed" "$OUT/again.log" || fail "rerun on a finished store recomputed jobs"
grep -q "ingesting" "$OUT/again.log" && fail "rerun on a finished store ingested again"
cmp "$OUT/again.ply" "$OUT/store.ply" || fail "rerun on a finished store changed colored.ply"
echo "ok: rerun on a finished store computes nothing and writes the same colored.ply"

# Without --data: a temporary store under $TMPDIR, gone afterwards, also on error.
mkdir -p "$OUT/tmp"
TMPDIR="$OUT/tmp" "$L" colorize "$OUT/bundle" --out "$OUT/tmpstore.ply" --no-refine --quiet >/dev/null
[ -z "$(ls -A "$OUT/tmp")" ] || fail "temporary store left in \$TMPDIR: $(ls "$OUT/tmp")"
mkdir -p "$OUT/broken/images"
cp "$OUT/bundle/camera.yaml" "$OUT/bundle/image_poses.txt" "$OUT/broken/"
cp "$OUT"/bundle/images/* "$OUT/broken/images/"
head -c 1048600 "$OUT/bundle/map.ply" >"$OUT/broken/map.ply"
if TMPDIR="$OUT/tmp" "$L" colorize "$OUT/broken" --out "$OUT/broken.ply" --quiet 2>"$OUT/broken.log"; then
  fail "a truncated map colorized"
fi
grep -q "truncated" "$OUT/broken.log" || fail "no 'truncated' in: $(cat "$OUT/broken.log")"
[ -z "$(ls -A "$OUT/tmp")" ] || fail "temporary store left in \$TMPDIR after an error"
echo "ok: no temporary store left behind, also on error"

python3 - "$OUT" "$computed" "$resumed" <<'PY' >"$OUT/figures.json"
import json, sys
out = sys.argv[1]
fig = {}
for n in ["store", "mem"]:
    e = json.load(open(f"{out}/{n}.eval.json"))
    fig[n] = {"color_error": e["color_error"]["overall"], "coverage": e["coverage"],
              "colored": e["colored"]}
fig["resume"] = {"computed": int(sys.argv[2]), "resumed": int(sys.argv[3])}
print(json.dumps(fig, indent=2))
PY
cat "$OUT/figures.json"
