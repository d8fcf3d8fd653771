#!/usr/bin/env bash
# The out-of-core coloring figure of issue 4: a synthetic map of POINTS
# points (default 100 M) colorized through the tile store under
# --cache-mb 512, measured with /usr/bin/time -v. Prints peak RSS and the
# ingest / normals / images / merge times; fails when peak RSS > 1.5 GB.
#   tests/bench/store_100m.sh [POINTS] [WORK_DIR]
# Environment:
#   LIMNER_BIN   directory of the limner binary (default build/bin)
#   BUNDLE       an existing bundle to color (read only), instead of making
#                WORK_DIR/bundle with `limner synth --densify 16 --images 8`
#                (100 M points in ~80 s: 16 samples per LiDAR return, so
#                the rig's images stay few and the map dense)
#   REFINE=0     colorize with --no-refine (refinement is on by default)
#   KEEP=1       keep WORK_DIR (default: removed at the end, it is large)
#   NICE=        run colorize at normal priority (default: under nice)
# Disk: ~50 bytes per point for the bundle, ~150 for the store, the
# spilled candidates and the output.
set -euo pipefail
POINTS=${1:-100000000}
WORK=${2:-/tmp/limner_store_bench_$POINTS}
L="${LIMNER_BIN:-build/bin}/limner"
mkdir -p "$WORK"

BUNDLE_DIR=${BUNDLE:-$WORK/bundle}
if [ ! -e "$BUNDLE_DIR/map.ply" ]; then
  /usr/bin/time -v nice "$L" synth --out "$BUNDLE_DIR" --points "$POINTS" --densify 16 --images 8 \
    --quiet 2>"$WORK/synth.time"
  echo "synth: $(grep 'Elapsed' "$WORK/synth.time" | awk '{print $NF}') wall, peak RSS $(grep 'Maximum resident' "$WORK/synth.time" | awk '{print $NF / 1024}') MB"
fi
refine=()
[ "${REFINE:-1}" = 0 ] && refine=(--no-refine)
rm -rf "$WORK/store" "$WORK/colored.ply"
/usr/bin/time -v ${NICE-nice} "$L" colorize "$BUNDLE_DIR" --out "$WORK/colored.ply" --report "$WORK/report.json" \
  --data "$WORK/store" --cache-mb 512 "${refine[@]}" 2>"$WORK/colorize.log"
grep -E '^colorize: (ingested|normals|image [0-9]+/|[0-9]+ of [0-9]+ image jobs|finished|[0-9]+ of [0-9]+ points)' "$WORK/colorize.log" || true
rss_kb=$(grep 'Maximum resident' "$WORK/colorize.log" | awk '{print $NF}')
wall=$(grep 'Elapsed' "$WORK/colorize.log" | awk '{print $NF}')
python3 - "$WORK/report.json" "$rss_kb" "$wall" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
t = r["timings_ms"]
rss_mb = int(sys.argv[2]) / 1024
print(json.dumps({"points": r["points"], "colored": r["colored"], "images": len(r["images"]),
                  "peak_rss_mb": round(rss_mb, 1), "wall": sys.argv[3],
                  "normals_s": round(t["normals"] / 1000, 1), "images_s": round(t["images"] / 1000, 1),
                  "merge_s": round(t["merge"] / 1000, 1),
                  "max_scene_points": max(im["scene_points"] for im in r["images"]),
                  "max_candidates": max(im["candidates"] for im in r["images"])}, indent=1))
PY
rss_mb=$((rss_kb / 1024))
[ "${KEEP:-0}" = 1 ] || rm -rf "$WORK/store" "$WORK/colored.ply"
if [ "$rss_mb" -le 1536 ]; then echo "ok: peak RSS $rss_mb MB <= 1536 MB"; else echo "FAIL: peak RSS $rss_mb MB > 1536 MB"; exit 1; fi
