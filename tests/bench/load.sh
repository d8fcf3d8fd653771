#!/usr/bin/env bash
# Load test for limnerd (not run by tests/run.sh): a processed session, then
# 8 concurrent `limner upload`s of a 2M-point map while 200 concurrent clients
# GET its LOD tiles (hierarchy and nodes), the provenance of random points and
# the session list / metrics. Half the clients keep one connection alive (as
# viewers do), half open a new one per request (as curl and scripts do).
# Prints every upload's time (and a failed one's stderr), the GET count,
# errors by kind and GET latency percentiles (p50/p95/p99) per kind and
# overall; exits 1 on any failed upload or GET. Usage:
#   LIMNER_BIN=build/bin tests/bench/load.sh [OUT_DIR]
# LIMNERD_ARGS adds daemon flags, e.g. "--http-max-threads 32 --listen-backlog 5
# --http-active 1000" to see what a fixed pool and httplib's own backlog do
# under this load; KEEP_ALIVE=half|all|none picks the clients that keep their
# connection; UPLOADS and CLIENTS change the counts.
set -euo pipefail
LIMNER_BIN="${LIMNER_BIN:-$(cd "$(dirname "$0")/../.." && pwd)/build/bin}"
OUT="${1:-/tmp/limner_load}"
UPLOADS="${UPLOADS:-8}"
CLIENTS="${CLIENTS:-200}"
KEEP_ALIVE="${KEEP_ALIVE:-half}"
PY=python3
[ -x /usr/bin/python3 ] && PY=/usr/bin/python3
mkdir -p "$OUT"
[ -f "$OUT/bundle/map.ply" ] ||
  "$LIMNER_BIN/limner" synth --out "$OUT/bundle" --points 2000000 --images 1 --quiet
PORT=$($PY -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
URL="http://127.0.0.1:$PORT"
rm -rf "$OUT/data"
# shellcheck disable=SC2086  # LIMNERD_ARGS is a list of flags
"$LIMNER_BIN/limnerd" --data "$OUT/data" --listen "127.0.0.1:$PORT" ${LIMNERD_ARGS:-} \
  2>"$OUT/limnerd.log" &
PID=$!
trap 'kill $PID 2>/dev/null || true' EXIT
for _ in $(seq 1 100); do curl -sf "$URL/healthz" >/dev/null && break; sleep 0.1; done
SID=$("$LIMNER_BIN/limner" upload "$OUT/bundle" --server "$URL" --process --no-refine 2>/dev/null |
  tail -1)
"$LIMNER_BIN/limner" wait "$SID" --server "$URL" --timeout 600 >/dev/null 2>&1
curl -sf "$URL/api/v1/sessions/$SID/tiles/hierarchy.json" >"$OUT/hierarchy.json"

rc=0
$PY - "$URL" "$SID" "$LIMNER_BIN/limner" "$OUT/bundle" "$OUT/hierarchy.json" "$UPLOADS" \
  "$CLIENTS" "$OUT/limnerd.log" "$KEEP_ALIVE" <<'PY' || rc=$?
import errno, http.client, json, random, re, socket, subprocess, sys, threading, time
from urllib.parse import urlparse
url, sid, limner, bundle, hierarchy, n_uploads, n_clients, log, keep_alive = sys.argv[1:10]
n_uploads, n_clients = int(n_uploads), int(n_clients)
host, port = urlparse(url).hostname, urlparse(url).port
CONNECT_TIMEOUT, READ_TIMEOUT = 10, 60  # the connect timeout `limner` uses
h = json.load(open(hierarchy))
nodes = [n['key'] for n in h['nodes']]
points = h.get('points', 2000000)
api = f'/api/v1/sessions/{sid}'

def netstat(name):  # kernel counter (whole host, every socket), e.g. ListenOverflows
    lines = open('/proc/net/netstat').read().split('\n')
    for head, vals in zip(lines[0::2], lines[1::2]):
        head, vals = head.split(), vals.split()
        if name in head: return int(vals[head.index(name)])
    return 0

stop = threading.Event()
lock = threading.Lock()
lat, connect_lat, errors, examples = {}, [], {}, {}

class Failure(Exception):
    def __init__(self, kind, detail): super().__init__(detail); self.kind = kind

class Client:
    def __init__(self, keep_alive): self.keep_alive, self.conn = keep_alive, None
    def close(self):
        if self.conn: self.conn.close()
        self.conn = None
    def get(self, path):
        if self.conn is None:
            self.conn = http.client.HTTPConnection(host, port, timeout=CONNECT_TIMEOUT)
            t0 = time.perf_counter()
            try:
                self.conn.connect()
            except socket.timeout as e:
                raise Failure('connect timeout', repr(e))
            except OSError as e:
                raise Failure('connect ' + errno.errorcode.get(e.errno, str(e.errno)), repr(e))
            with lock: connect_lat.append(time.perf_counter() - t0)
            self.conn.sock.settimeout(READ_TIMEOUT)
        try:
            self.conn.request('GET', path, headers={} if self.keep_alive else {'Connection': 'close'})
            r = self.conn.getresponse()
            body = r.read()
        except socket.timeout as e:
            raise Failure('timeout', repr(e))
        except (ConnectionError, http.client.RemoteDisconnected) as e:
            raise Failure('reset/closed', repr(e))
        except http.client.IncompleteRead as e:
            raise Failure('truncated body', repr(e))
        except (http.client.HTTPException, OSError) as e:
            raise Failure('other ' + type(e).__name__, repr(e))
        if r.status != 200: raise Failure(f'HTTP {r.status}', body[:200].decode(errors='replace'))
        if not self.keep_alive or r.will_close: self.close()

def getter(i):
    rng = random.Random(i)
    client = Client(keep_alive=keep_alive == 'all' or (keep_alive == 'half' and i % 2 == 0))
    kinds = ['node', 'node', 'provenance', 'other']
    k = 0
    while not stop.is_set():
        kind = kinds[(i + k) % len(kinds)]
        k += 1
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
            client.get(path)
            with lock: lat.setdefault(kind, []).append(time.perf_counter() - t0)
        except Failure as f:
            client.close()
            with lock:
                errors[f.kind] = errors.get(f.kind, 0) + 1
                examples.setdefault(f.kind, f'{path} after {time.perf_counter() - t0:.1f} s: {f}')

def uploader(results, i):
    t0 = time.perf_counter()
    r = subprocess.run([limner, 'upload', bundle, '--server', url], capture_output=True, text=True)
    results[i] = (r.returncode, time.perf_counter() - t0, r.stderr.strip())

overflows0 = netstat('ListenOverflows')
getters = [threading.Thread(target=getter, args=(i,)) for i in range(n_clients)]
for t in getters: t.start()
results = [None] * n_uploads
t0 = time.perf_counter()
ups = [threading.Thread(target=uploader, args=(results, i)) for i in range(n_uploads)]
for t in ups: t.start()
for t in ups: t.join()
wall = time.perf_counter() - t0
stop.set()
for t in getters: t.join()
overflows = netstat('ListenOverflows') - overflows0

def q(v, p): return v[min(len(v) - 1, int(p * len(v)))] * 1000
failed = [i for i, r in enumerate(results) if r[0] != 0]
print(f'uploads: {n_uploads - len(failed)} ok, {len(failed)} failed, {wall:.1f} s wall; each (s): '
      + ' '.join(f'{r[1]:.1f}' + ('' if r[0] == 0 else '(FAILED)') for r in results))
for i in failed:
    print(f'  upload {i} failed (exit {results[i][0]}): {results[i][2][-400:]}')
everything = sorted(x for v in lat.values() for x in v)
n_err = sum(errors.values())
n_keep = {'all': n_clients, 'none': 0}.get(keep_alive, (n_clients + 1) // 2)
print(f'GETs: {len(everything)} ok, {n_err} failed, from {n_clients} clients '
      f'({n_keep} keep-alive, {n_clients - n_keep} new connection per request), '
      f'{len(nodes)} nodes, {points} points')
for kind, v in sorted(lat.items()) + [('all', everything)]:
    v.sort()
    if not v: continue
    print(f'  {kind:>10}: {len(v):6d} ok, p50 {q(v, 0.5):7.1f} ms, p95 {q(v, 0.95):7.1f} ms, '
          f'p99 {q(v, 0.99):7.1f} ms, max {v[-1] * 1000:7.1f} ms')
slow = sum(x > 1 for x in everything)
connect_lat.sort()
if connect_lat:
    print(f'  connects: {len(connect_lat)}, p99 {q(connect_lat, 0.99):.1f} ms, '
          f'max {connect_lat[-1] * 1000:.1f} ms; GETs over 1 s: {slow}')
print(f'GET errors: {n_err}' + ''.join(f'\n  {k}: {n} (e.g. {examples[k][:300]})'
                                       for k, n in sorted(errors.items())))
# The daemon's view: statuses it logged (4xx/5xx) and its HTTP worker peak.
statuses = {}
for line in open(log, errors='replace'):
    m = re.search(r' status=(\d+) ', line)
    if m and not m.group(1).startswith('2'):
        statuses[m.group(1)] = statuses.get(m.group(1), 0) + 1
peak = '?'
try:
    conn = http.client.HTTPConnection(host, port, timeout=10)
    conn.request('GET', '/metrics')
    m = re.search(r'^limnerd_http_workers_peak (\S+)', conn.getresponse().read().decode(), re.M)
    peak = m.group(1) if m else '?'
except Exception:
    pass
print(f'daemon: non-2xx responses logged {sum(statuses.values())} {statuses or ""}, '
      f'HTTP workers peak {peak}; kernel ListenOverflows (all sockets of this host) {overflows}')
sys.exit(1 if failed or n_err else 0)
PY
if [ "$rc" -ne 0 ]; then echo "load: FAILED" >&2; exit 1; fi
echo "load: ok"
