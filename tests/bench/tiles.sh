#!/usr/bin/env bash
# Tile serving throughput: wrk, 16 connections on loopback, against the LOD
# node requests of a processed session (every node of the session in turn,
# as a viewer fetches them), then nginx serving the same node bytes as
# static files, in one run; prints requests/s, p99 and the ratio, and
# writes tests/bench/out/tiles.json. Targets: >= 5,000 req/s, p99 <= 20 ms.
#   tests/bench/tiles.sh [--points N] [--duration S]
# Installs wrk and nginx with apt-get if missing. LIMNER_BIN: the binaries
# (default build/bin).
set -euo pipefail
LIMNER_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
export LIMNER_ROOT
LIMNER_BIN="${LIMNER_BIN:-$LIMNER_ROOT/build/bin}"
POINTS=1000000
DURATION=10
CONNECTIONS=16
while [ $# -gt 0 ]; do
  case "$1" in
    --points) POINTS="$2"; shift 2 ;;
    --duration) DURATION="$2"; shift 2 ;;
    *) echo "usage: $0 [--points N] [--duration S]" >&2; exit 2 ;;
  esac
done
PY=python3
[ -x /usr/bin/python3 ] && PY=/usr/bin/python3

missing=()
command -v wrk >/dev/null 2>&1 || missing+=(wrk)
command -v nginx >/dev/null 2>&1 || [ -x /usr/sbin/nginx ] || missing+=(nginx)
if [ ${#missing[@]} -gt 0 ]; then
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi
NGINX=$(command -v nginx || echo /usr/sbin/nginx)

OUT="$LIMNER_ROOT/tests/bench/out/tiles"
rm -rf "$OUT" && mkdir -p "$OUT"
DAEMON_PID="" NGINX_PID=""
cleanup() {
  [ -n "$DAEMON_PID" ] && kill "$DAEMON_PID" 2>/dev/null && wait "$DAEMON_PID" 2>/dev/null
  [ -n "$NGINX_PID" ] && kill "$NGINX_PID" 2>/dev/null && wait "$NGINX_PID" 2>/dev/null
  true
}
trap cleanup EXIT
free_port() { $PY -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
wait_http() {
  for _ in $(seq 1 100); do
    curl -s -o /dev/null "$1" && return 0
    sleep 0.1
  done
  echo "no answer from $1" >&2
  exit 1
}

# A processed session.
"$LIMNER_BIN/limner" synth --out "$OUT/bundle" --points "$POINTS" --images 8 --quiet
PORT=$(free_port)
URL="http://127.0.0.1:$PORT"
"$LIMNER_BIN/limnerd" --data "$OUT/data" --listen "127.0.0.1:$PORT" --threads 2 2>"$OUT/limnerd.log" &
DAEMON_PID=$!
wait_http "$URL/healthz"
SID=$("$LIMNER_BIN/limner" upload "$OUT/bundle" --server "$URL" --process --no-refine 2>/dev/null | tail -1)
"$LIMNER_BIN/limner" wait "$SID" --server "$URL" --timeout 600 >/dev/null 2>&1
API="$URL/api/v1/sessions/$SID/tiles"
if [ "$(curl -s -o /dev/null -w '%{http_code}' "$API/hierarchy.json")" != 200 ]; then
  # Serving is what is measured here: until the daemon processes on the
  # tile store, the CLI makes the session's store.
  echo "note: the daemon left no tile store; making it with limner colorize --data"
  "$LIMNER_BIN/limner" colorize "$OUT/bundle" --out "$OUT/colored.ply" \
    --data "$OUT/data/sessions/$SID/store" --no-refine --quiet
fi
curl -sf "$API/hierarchy.json" -o "$OUT/hierarchy.json"

# The same node bytes as static files for nginx, and wrk's request list.
mkdir -p "$OUT/static/nodes"
$PY - "$OUT/hierarchy.json" "$API" "$OUT" <<'PY'
import json, sys, urllib.request
h = json.load(open(sys.argv[1]))
api, out = sys.argv[2], sys.argv[3]
paths, total = [], 0
for n in h['nodes']:
    q = f"mode=reliability&v={n['version']}"
    body = urllib.request.urlopen(f"{api}/nodes/{n['key']}.bin?{q}").read()
    open(f"{out}/static/nodes/{n['key']}.bin", 'wb').write(body)
    paths.append((n['key'], q))
    total += len(body)
with open(f'{out}/requests.lua', 'w') as f:
    f.write('-- one request per node in turn\nlocal paths = {\n')
    for key, q in paths:
        f.write(f'  "{key}.bin?{q}",\n')
    f.write('}\nlocal prefix = os.getenv("PREFIX")\nlocal i = 0\n'
            'request = function()\n  i = i % #paths + 1\n'
            '  return wrk.format("GET", prefix .. paths[i])\nend\n')
print(f"{len(paths)} nodes, {h['points']} points, mean node {total / len(paths) / 1024:.1f} KiB")
PY

NPORT=$(free_port)
mkdir -p "$OUT/nginx/logs"
cat >"$OUT/nginx/nginx.conf" <<EOF
worker_processes auto;
pid $OUT/nginx/nginx.pid;
error_log $OUT/nginx/logs/error.log warn;
events { worker_connections 1024; }
http {
  access_log off;
  sendfile on;
  tcp_nopush on;
  keepalive_requests 100000;
  types { application/octet-stream bin; }
  server {
    listen 127.0.0.1:$NPORT;
    root $OUT/static;
    location /nodes/ { add_header Cache-Control no-cache; etag on; }
  }
}
EOF
"$NGINX" -p "$OUT/nginx" -c "$OUT/nginx/nginx.conf" -g 'daemon off;' 2>>"$OUT/nginx/logs/stderr.log" &
NGINX_PID=$!
wait_http "http://127.0.0.1:$NPORT/nodes/0-0-0-0.bin"

run_wrk() {  # name base-url path-prefix [duration]
  PREFIX="$3" wrk -t2 -c"$CONNECTIONS" -d"${4:-$DURATION}s" --latency -s "$OUT/requests.lua" "$2" \
    >"$OUT/wrk_$1.txt"
}
# Warm-up: limnerd encodes each node once, then serves it from its cache.
run_wrk warmup "$URL" "/api/v1/sessions/$SID/tiles/nodes/" 2
echo "== limnerd: GET /api/v1/sessions/{sid}/tiles/nodes/{key}.bin, $CONNECTIONS connections, ${DURATION} s"
run_wrk limnerd "$URL" "/api/v1/sessions/$SID/tiles/nodes/"
cat "$OUT/wrk_limnerd.txt"
echo "== nginx: the same bytes as static files"
run_wrk nginx "http://127.0.0.1:$NPORT" "/nodes/"
cat "$OUT/wrk_nginx.txt"

$PY - "$OUT" "$CONNECTIONS" <<'PY'
import json, re, sys
out = sys.argv[1]
def parse(name):
    t = open(f'{out}/wrk_{name}.txt').read()
    rps = float(re.search(r'Requests/sec:\s+([\d.]+)', t).group(1))
    m = re.search(r'^\s+99%\s+([\d.]+)(us|ms|s)\s*$', t, re.M)
    p99 = float(m.group(1)) * {'us': 1e-3, 'ms': 1.0, 's': 1e3}[m.group(2)]
    errors = re.search(r'Non-2xx or 3xx responses: (\d+)', t)
    transfer = re.search(r'Transfer/sec:\s+([\d.]+\w+)', t).group(1)
    return {'requests_per_s': rps, 'p99_ms': p99, 'non_2xx': int(errors.group(1)) if errors else 0,
            'transfer_per_s': transfer}
r = {'connections': int(sys.argv[2]), 'limnerd': parse('limnerd'), 'nginx': parse('nginx')}
r['ratio_limnerd_to_nginx'] = r['limnerd']['requests_per_s'] / r['nginx']['requests_per_s']
r['targets'] = {'requests_per_s': 5000, 'p99_ms': 20}
r['met'] = r['limnerd']['requests_per_s'] >= 5000 and r['limnerd']['p99_ms'] <= 20 and r['limnerd']['non_2xx'] == 0
json.dump(r, open(f'{out}/../tiles.json', 'w'), indent=2)
l, n = r['limnerd'], r['nginx']
print(f"limnerd: {l['requests_per_s']:.0f} req/s, p99 {l['p99_ms']:.2f} ms, {l['transfer_per_s']}/s, non-2xx {l['non_2xx']}")
print(f"nginx:   {n['requests_per_s']:.0f} req/s, p99 {n['p99_ms']:.2f} ms, {n['transfer_per_s']}/s")
print(f"ratio limnerd / nginx: {r['ratio_limnerd_to_nginx']:.2f}; targets (>= 5000 req/s, p99 <= 20 ms) "
      + ('met' if r['met'] else 'NOT met'))
PY
