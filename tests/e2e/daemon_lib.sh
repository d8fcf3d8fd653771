# Helpers for the daemon tests: start limnerd on a free loopback port with
# its own data dir, stop it on exit, talk to it with curl.
source "$(dirname "${BASH_SOURCE[0]}")/lib.sh"
LIMNER_ROOT="${LIMNER_ROOT:-$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)}"
# These scripts call python3 a hundred times; a version-manager shim in
# front of it can cost most of a second per call.
if [ -x /usr/bin/python3 ]; then python3() { /usr/bin/python3 "$@"; }; fi
LIMNERD="$LIMNER_BIN/limnerd"
L="$LIMNER_BIN/limner"
DAEMON_PID=""

free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }

# start_daemon DATA_DIR PORT LOG [extra flags...]: returns once /healthz answers.
start_daemon() {
  local data="$1" port="$2" log="$3"; shift 3
  "$LIMNERD" --data "$data" --listen "127.0.0.1:$port" "$@" 2>>"$log" &
  DAEMON_PID=$!
  for _ in $(seq 1 100); do
    if curl -sf "http://127.0.0.1:$port/healthz" >/dev/null 2>&1; then return 0; fi
    kill -0 "$DAEMON_PID" 2>/dev/null || { cat "$log"; fail "limnerd exited at startup"; }
    sleep 0.1
  done
  fail "limnerd did not answer /healthz on port $port"
}

stop_daemon() {
  if [ -n "$DAEMON_PID" ] && kill -0 "$DAEMON_PID" 2>/dev/null; then
    kill "$DAEMON_PID" 2>/dev/null || true
    wait "$DAEMON_PID" 2>/dev/null || true
  fi
  DAEMON_PID=""
}
trap stop_daemon EXIT

# Compares two colored PLYs by source_index: identical rgb and image_id for
# every point, and the same point set.
same_colors() {
  python3 - "$1" "$2" <<'PY'
import sys, struct
def read(path):
    data = open(path, 'rb').read()
    end = data.index(b'end_header\n') + len(b'end_header\n')
    header = data[:end].decode().split('\n')
    n = int([l for l in header if l.startswith('element vertex')][0].split()[2])
    props = [l.split()[1:] for l in header if l.startswith('property')]
    fmt = {'double': 'd', 'float': 'f', 'uchar': 'B', 'uint': 'I', 'int': 'i'}
    names = [p[1] for p in props]
    rec = struct.Struct('<' + ''.join(fmt[p[0]] for p in props))
    rows = {}
    for t in rec.iter_unpack(data[end:end + n * rec.size]):
        r = dict(zip(names, t))
        rows[r['source_index']] = ((r['red'], r['green'], r['blue']), r['image_id'])
    return n, rows
na, a = read(sys.argv[1]); nb, b = read(sys.argv[2])
assert na == nb, f'{na} vs {nb} points'
assert a.keys() == b.keys(), 'different source_index sets'
diff = [k for k in a if a[k] != b[k]]
assert not diff, f'{len(diff)} points differ, e.g. {diff[0]}: {a[diff[0]]} vs {b[diff[0]]}'
colored = sum(1 for v in a.values() if v[1] >= 0)
assert colored > 0, 'nothing colored'
print(f'{na} points, {colored} colored, identical rgb and image_id')
PY
}
