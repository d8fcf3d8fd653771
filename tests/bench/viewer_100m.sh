#!/usr/bin/env bash
# First colored frame of a big session in headless Chromium (issue 6: a
# 100 M-point session within 2 s of page load, only the visible nodes
# fetched).
#
#   tests/bench/viewer_100m.sh                      # synth + upload + process, then measure
#   tests/bench/viewer_100m.sh --bundle DIR         # reuse a bundle: upload + process, measure
#   tests/bench/viewer_100m.sh --data DIR --sid SID # reuse a processed daemon data dir: measure
#
# Environment: LIMNER_BIN (default build/bin), POINTS (100000000), DENSIFY
# (16: samples per LiDAR return, see `limner synth --densify`), IMAGES (8),
# WORK (/work/bigD/viewer_100m: bundle and data, several GB), CACHE_MB (512),
# RUNS (3 page loads, each on a freshly started daemon), SETTLE_MS (120000:
# how long a load may take to fetch every node it selects), WEB_DIR (the
# built viewer, default web/dist; built when missing).
# Prints the figures and writes tests/bench/out/viewer_100m.json.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
BIN="${LIMNER_BIN:-$ROOT/build/bin}"
POINTS="${POINTS:-100000000}"
DENSIFY="${DENSIFY:-16}"
IMAGES="${IMAGES:-8}"
WORK="${WORK:-/work/bigD/viewer_100m}"
CACHE_MB="${CACHE_MB:-512}"
RUNS="${RUNS:-3}"
OUT="$ROOT/tests/bench/out"
mkdir -p "$OUT" "$WORK"
BUNDLE="" DATA="" SID=""
while [ $# -gt 0 ]; do
  case "$1" in
    --bundle) BUNDLE="$2"; shift 2 ;;
    --data) DATA="$2"; shift 2 ;;
    --sid) SID="$2"; shift 2 ;;
    *) echo "unknown argument $1" >&2; exit 2 ;;
  esac
done
[ -n "$DATA" ] || DATA="$WORK/data"
if [ -n "$SID" ] && [ ! -d "$DATA/sessions/$SID/store" ]; then
  echo "no processed session $SID in $DATA" >&2
  exit 2
fi
WEB_DIR="${WEB_DIR:-$ROOT/web/dist}"
[ -f "$WEB_DIR/index.html" ] || (cd "$ROOT/web" && npm ci --no-audit --no-fund && LIMNER_WEB_OUT="$WEB_DIR" npm run build)
[ -d "$ROOT/tests/browser/node_modules/playwright-core" ] ||
  (cd "$ROOT/tests/browser" && npm ci --no-audit --no-fund)

now() { date +%s.%N; }
since() { python3 -c "print(f'{$(now) - $1:.1f}')"; }
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
PORT=$(free_port)
URL="http://127.0.0.1:$PORT"
DAEMON_PID=""
start_daemon() {
  "$BIN/limnerd" --data "$DATA" --listen "127.0.0.1:$PORT" --threads 2 --cache-mb "$CACHE_MB" \
    --max-map-mb 65536 --web-dir "$WEB_DIR" 2>>"$WORK/limnerd.log" &
  DAEMON_PID=$!
  for _ in $(seq 1 200); do
    curl -sf "$URL/healthz" >/dev/null 2>&1 && return 0
    sleep 0.05
  done
  echo "limnerd did not start" >&2
  exit 1
}
hwm_kb() { awk '/VmHWM/ {print $2}' "/proc/$DAEMON_PID/status"; }
stop_daemon() {
  [ -n "$DAEMON_PID" ] && kill "$DAEMON_PID" 2>/dev/null && wait "$DAEMON_PID" 2>/dev/null || true
  DAEMON_PID=""
}
trap stop_daemon EXIT

SYNTH_S=null UPLOAD_S=null PROCESS_S=null PROCESS_HWM=null
if [ -z "$SID" ]; then
  if [ -z "$BUNDLE" ]; then
    BUNDLE="$WORK/bundle"
    t=$(now)
    nice "$BIN/limner" synth --out "$BUNDLE" --points "$POINTS" --densify "$DENSIFY" \
      --images "$IMAGES" --quiet
    SYNTH_S=$(since "$t")
    echo "synth: $POINTS points (densify $DENSIFY), $IMAGES images in $SYNTH_S s"
  fi
  rm -rf "$DATA"
  start_daemon
  t=$(now)
  SID=$("$BIN/limner" upload "$BUNDLE" --server "$URL" --process --no-refine 2>"$WORK/upload.err" | tail -1) || true
  if ! [[ "$SID" =~ ^[0-9a-f]{16}$ ]]; then
    # The map PUT ingests and computes normals before it answers; on a
    # loaded 2-core machine 100 M points take longer than the client's read
    # timeout (600 s). The daemon carries on: wait for the map, then send
    # the camera, the images and the process request by hand.
    SID=$(sed -n 's/^upload: session \([0-9a-f]\{16\}\)$/\1/p' "$WORK/upload.err")
    [[ "$SID" =~ ^[0-9a-f]{16}$ ]] || { cat "$WORK/upload.err"; exit 1; }
    echo "upload client gave up ($(tail -1 "$WORK/upload.err")); finishing the upload with curl"
    API="$URL/api/v1/sessions/$SID"
    until curl -s "$API" | python3 -c "import json,sys; sys.exit(0 if json.load(sys.stdin)['map'] else 1)"; do
      kill -0 "$DAEMON_PID" || { echo "limnerd died" >&2; exit 1; }
      sleep 5
    done
    curl -sf -X PUT --data-binary "@$BUNDLE/camera.yaml" "$API/cameras/synth_cam" >/dev/null
    while read -r name x y z qx qy qz qw _; do
      [[ "$name" =~ ^# ]] && continue
      curl -sf -X PUT --data-binary "@$BUNDLE/images/$name" \
        "$API/images/$name?camera=synth_cam&pose=$x,$y,$z,$qx,$qy,$qz,$qw" >/dev/null
    done <"$BUNDLE/image_poses.txt"
    curl -sf -X POST -H 'Content-Type: application/json' -d '{"refine":false}' "$API/process" >/dev/null
  fi
  UPLOAD_S=$(since "$t")
  "$BIN/limner" wait "$SID" --server "$URL" --timeout 36000 >/dev/null
  PROCESS_S=$(since "$t")
  PROCESS_HWM=$(hwm_kb)
  echo "session $SID: upload (ingest included) $UPLOAD_S s, processed after $PROCESS_S s," \
    "limnerd peak RSS $((PROCESS_HWM / 1024)) MB"
  stop_daemon
fi

# Each run: a fresh daemon (no node cache in memory, files from the last
# merge on disk), one page load, limnerd's peak RSS during it.
RESULTS=()
for run in $(seq 1 "$RUNS"); do
  start_daemon
  node "$ROOT/tests/browser/first_frame.mjs" "$URL" "$SID" "$WORK/first_frame_$run.json" \
    "$OUT/viewer_100m_$run.png" >/dev/null || { cat "$WORK/first_frame_$run.json"; exit 1; }
  hwm=$(hwm_kb)
  stop_daemon
  python3 - "$WORK/first_frame_$run.json" "$hwm" <<'PY'
import json, sys
r = json.load(open(sys.argv[1])); r['limnerd_vmhwm_mb'] = int(sys.argv[2]) / 1024
json.dump(r, open(sys.argv[1], 'w'), indent=2)
print(f"run: first colored frame {r['first_colored_frame_ms']} ms after navigation start "
      f"({r['nodes_fetched_at_first_frame']} nodes fetched, {r['points_at_first_frame']:,} points drawn, "
      f"{r['hierarchy_requests_at_first_frame']} hierarchy requests / {r['hierarchy_bytes_at_first_frame']:,} bytes before it); "
      f"{'settled' if r['settled'] else 'not settled'} after {r['settled_ms']} ms: {r['nodes_fetched']} node requests by the viewer, "
      f"{r['node_requests']} on the wire, {r['nodes_drawn']} drawn, of {r['nodes_total']} nodes "
      f"({r['points_drawn']:,} of {r['points_total']:,} points); limnerd VmHWM {r['limnerd_vmhwm_mb']:.0f} MB")
PY
  RESULTS+=("$WORK/first_frame_$run.json")
done

python3 - "$OUT/viewer_100m.json" "$SID" "$SYNTH_S" "$UPLOAD_S" "$PROCESS_S" "$PROCESS_HWM" \
  "$DATA/sessions/$SID/store" "${RESULTS[@]}" <<'PY'
import json, os, statistics, sys
out, sid, synth, upload, process, hwm, store = sys.argv[1:8]
runs = [json.load(open(p)) for p in sys.argv[8:]]
f = lambda s: None if s == 'null' else float(s)
ms = [r['first_colored_frame_ms'] for r in runs]
node_dir = os.path.join(store, 'nodes')
files = [n for n in os.listdir(node_dir) if n.endswith('.lmn')] if os.path.isdir(node_dir) else []
summary = {
    'session': sid, 'points': runs[0]['points_total'], 'nodes_total': runs[0]['nodes_total'],
    'synth_s': f(synth), 'upload_s': f(upload), 'processed_s': f(process),
    'limnerd_processing_vmhwm_mb': None if hwm == 'null' else int(hwm) / 1024,
    'node_files': len(files),
    'node_files_mb': sum(os.path.getsize(os.path.join(node_dir, n)) for n in files) / 2**20,
    'first_colored_frame_ms': ms, 'first_colored_frame_ms_median': statistics.median(ms),
    'target_ms': 2000,
    'hierarchy_bytes_at_first_frame': [r.get('hierarchy_bytes_at_first_frame') for r in runs],
    'runs': runs,
}
json.dump(summary, open(out, 'w'), indent=2)
print(f"{summary['points']:,} points, {summary['nodes_total']} nodes: first colored frame median "
      f"{summary['first_colored_frame_ms_median']:.0f} ms (runs {ms}; target <= 2000) -> {out}")
PY
