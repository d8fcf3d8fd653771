#!/usr/bin/env bash
# Load test for limnerd (not run by tests/run.sh): a processed session, then
# 8 concurrent uploads of a 2M-point map while 200 concurrent clients GET its
# LOD tiles (hierarchy and nodes), the provenance of random points, and the
# session list / metrics; prints upload times and GET latency percentiles
# (p50/p99), per kind and overall. Usage:
#   LIMNER_BIN=build/bin tests/bench/load.sh [OUT_DIR]
set -euo pipefail
LIMNER_BIN="${LIMNER_BIN:-$(cd "$(dirname "$0")/../.." && pwd)/build/bin}"
OUT="${1:-/tmp/limner_load}"
PY=python3
[ -x /usr/bin/python3 ] && PY=/usr/bin/python3
mkdir -p "$OUT"
[ -f "$OUT/bundle/map.ply" ] ||
  "$LIMNER_BIN/limner" synth --out "$OUT/bundle" --points 2000000 --images 1 --quiet
PORT=$($PY -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
URL="http://127.0.0.1:$PORT"
rm -rf "$OUT/data"
"$LIMNER_BIN/limnerd" --data "$OUT/data" --listen "127.0.0.1:$PORT" --http-threads 32 \
  2>"$OUT/limnerd.log" &
PID=$!
trap 'kill $PID 2>/dev/null || true' EXIT
for _ in $(seq 1 100); do curl -sf "$URL/healthz" >/dev/null && break; sleep 0.1; done
SID=$("$LIMNER_BIN/limner" upload "$OUT/bundle" --server "$URL" --process --no-refine 2>/dev/null |
  tail -1)
"$LIMNER_BIN/limner" wait "$SID" --server "$URL" --timeout 600 >/dev/null 2>&1
curl -sf "$URL/api/v1/sessions/$SID/tiles/hierarchy.json" >"$OUT/hierarchy.json"

$PY - "$URL" "$SID" "$LIMNER_BIN/limner" "$OUT/bundle" "$OUT/hierarchy.json" <<'PY'
import json, random, subprocess, sys, threading, time, urllib.request
url, sid, limner, bundle, hierarchy = sys.argv[1:6]
h = json.load(open(hierarchy))
nodes = [n['key'] for n in h['nodes']]
points = h.get('points', 2000000)
api = f'/api/v1/sessions/{sid}'
stop = threading.Event()
lat, errors = {}, [0]
lock = threading.Lock()
def getter(i):
    rng = random.Random(i)
    kinds = ['node', 'node', 'provenance', 'other']
    k = 0
    while not stop.is_set():
        kind = kinds[(i + k) % len(kinds)]
        if kind == 'node':
            mode = rng.choice(['reliability', 'first', 'mean'])
            path = f'{api}/tiles/nodes/{rng.choice(nodes)}.bin?mode={mode}'
        elif kind == 'provenance':
            path = f'{api}/points/{rng.randrange(points)}/provenance'
        else:
            path = rng.choice(['/healthz', '/api/v1/sessions', api, f'{api}/tiles/hierarchy.json',
                               '/metrics'])
        t0 = time.perf_counter()
        try:
            urllib.request.urlopen(url + path, timeout=30).read()
            with lock: lat.setdefault(kind, []).append(time.perf_counter() - t0)
        except Exception:
            with lock: errors[0] += 1
        k += 1
def uploader(results, i):
    t0 = time.perf_counter()
    r = subprocess.run([limner, 'upload', bundle, '--server', url], capture_output=True, text=True)
    results[i] = (r.returncode, time.perf_counter() - t0)
    if r.returncode != 0: print(f'upload {i} failed: {r.stderr.strip()[-300:]}')
getters = [threading.Thread(target=getter, args=(i,)) for i in range(200)]
for t in getters: t.start()
results = [None] * 8
t0 = time.perf_counter()
ups = [threading.Thread(target=uploader, args=(results, i)) for i in range(8)]
for t in ups: t.start()
for t in ups: t.join()
wall = time.perf_counter() - t0
stop.set()
for t in getters: t.join()
def q(v, p): return v[min(len(v) - 1, int(p * len(v)))] * 1000
print(f'uploads: 8 x 2M points in {wall:.1f} s wall, each {min(r[1] for r in results):.1f}-'
      f'{max(r[1] for r in results):.1f} s, failures {sum(r[0] != 0 for r in results)}')
everything = sorted(x for v in lat.values() for x in v)
for kind, v in sorted(lat.items()) + [('all', everything)]:
    v.sort()
    print(f'GETs {kind:>10}: {len(v)} ok, p50 {q(v, 0.5):.1f} ms, p99 {q(v, 0.99):.1f} ms, '
          f'max {v[-1] * 1000:.1f} ms')
print(f'GET errors: {errors[0]} (200 clients, {len(nodes)} nodes, {points} points)')
PY
