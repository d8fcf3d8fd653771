#!/usr/bin/env bash
# The out-of-core coloring figure of issue 4: a synthetic map of POINTS
# points (default 100 M) colorized through the tile store under
# --cache-mb 512, measured with /usr/bin/time -v. Prints peak RSS and the
# ingest / normals / images / merge times; fails when peak RSS > 1.5 GB.
#   tests/bench/store_100m.sh [POINTS] [WORK_DIR]     (LIMNER_BIN: default build/bin)
# Disk: about 300 bytes per point in WORK_DIR (bundle, store, spills, output).
set -euo pipefail
POINTS=${1:-100000000}
WORK=${2:-/tmp/limner_store_bench_$POINTS}
L="${LIMNER_BIN:-build/bin}/limner"
mkdir -p "$WORK"

if [ ! -e "$WORK/bundle/map.ply" ]; then
  /usr/bin/time -v "$L" synth --out "$WORK/bundle" --points "$POINTS" --quiet 2>"$WORK/synth.time"
  echo "synth: $(grep 'Elapsed' "$WORK/synth.time" | awk '{print $NF}') wall, peak RSS $(grep 'Maximum resident' "$WORK/synth.time" | awk '{print $NF / 1024}') MB"
fi
rm -rf "$WORK/store" "$WORK/colored.ply"
/usr/bin/time -v "$L" colorize "$WORK/bundle" --out "$WORK/colored.ply" --report "$WORK/report.json" \
  --data "$WORK/store" --cache-mb 512 2>"$WORK/colorize.log"
grep -E '^colorize: (ingested|normals|[0-9]+ of [0-9]+ image jobs|finished|[0-9]+ of [0-9]+ points)' "$WORK/colorize.log" || true
rss_kb=$(grep 'Maximum resident' "$WORK/colorize.log" | awk '{print $NF}')
wall=$(grep 'Elapsed' "$WORK/colorize.log" | awk '{print $NF}')
python3 - "$WORK/report.json" "$rss_kb" "$wall" "$POINTS" <<'PY'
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
if [ "$rss_mb" -le 1536 ]; then echo "ok: peak RSS $rss_mb MB <= 1536 MB"; else echo "FAIL: peak RSS $rss_mb MB > 1536 MB"; exit 1; fi
