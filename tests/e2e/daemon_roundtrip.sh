#!/usr/bin/env bash
# Upload -> process -> wait -> export through limnerd over loopback HTTP must
# give exactly what `limner colorize` gives on the same bundle; provenance of
# sampled points lists their candidates and the chosen one matches the export.
source "$(dirname "$0")/daemon_lib.sh"
OUT="$LIMNER_TEST_OUT/daemon_roundtrip"
rm -rf "$OUT" && mkdir -p "$OUT"
"$L" synth --out "$OUT/bundle" --points 300000 --images 8 --quiet
PORT=$(free_port)
URL="http://127.0.0.1:$PORT"
start_daemon "$OUT/data" "$PORT" "$OUT/limnerd.log" --threads 2

# 1. The image_poses.txt form, without refinement.
"$L" colorize "$OUT/bundle" --out "$OUT/cli.ply" --report "$OUT/cli.json" --no-refine --quiet
t0=$(date +%s.%N)
SID=$("$L" upload "$OUT/bundle" --server "$URL" --process --no-refine 2>"$OUT/upload.err" | tail -1)
[[ "$SID" =~ ^[0-9a-f]{16}$ ]] || fail "upload printed '$SID' as the session id"
"$L" wait "$SID" --server "$URL" --timeout 120 2>/dev/null
"$L" export "$SID" --out "$OUT/daemon.ply" --server "$URL" 2>/dev/null
t1=$(date +%s.%N)
echo "ok: upload+process+export of 300k points / 8 images in $(python3 -c "print(round($t1-$t0,1))") s"
same_colors "$OUT/cli.ply" "$OUT/daemon.ply"
cmp -s "$OUT/cli.ply" "$OUT/daemon.ply" && echo "ok: export is byte-identical to limner colorize"

curl -sf "$URL/api/v1/sessions/$SID/images" >"$OUT/images.json"
python3 - "$OUT/images.json" "$OUT/cli.json" <<'PY'
import json, sys
d, c = json.load(open(sys.argv[1])), json.load(open(sys.argv[2]))
assert d['points'] == c['points'] and d['colored'] == c['colored'], (d['colored'], c['colored'])
for a, b in zip(d['images'], c['images']):
    for k in ('name', 'camera', 'status', 'T_world_camera', 'T_world_camera_coarse',
              'reprojection_error_px', 'points_colored', 'exposure_gain'):
        assert a[k] == b[k], (a['name'], k, a[k], b[k])
assert len(d['images']) == len(c['images']) == 8
print('ok: GET images equals the CLI report (names, status, poses, counts, gains)')
PY

# Provenance of sampled points, checked against the export.
python3 - "$OUT/daemon.ply" "$URL/api/v1/sessions/$SID" <<'PY'
import json, struct, sys, urllib.request, random
data = open(sys.argv[1], 'rb').read()
end = data.index(b'end_header\n') + len(b'end_header\n')
rec = struct.Struct('<dddBBBIif')
rows = {t[6]: t for t in rec.iter_unpack(data[end:])}
colored = [k for k, t in rows.items() if t[7] >= 0]
uncolored = [k for k, t in rows.items() if t[7] < 0]
random.seed(3)
multi = 0
for k in random.sample(colored, 40) + random.sample(uncolored, 5):
    p = json.load(urllib.request.urlopen(f'{sys.argv[2]}/points/{k}/provenance'))
    t = rows[k]
    assert p['source_index'] == k
    assert p['image_id'] == t[7], (k, p['image_id'], t[7])
    assert p['rgb'] == list(t[3:6]), (k, p['rgb'], t[3:6])
    assert [round(v, 6) for v in p['position']] == [round(v, 6) for v in t[:3]]
    chosen = [c for c in p['candidates'] if c['chosen']]
    if t[7] < 0:
        assert not chosen and not p['candidates'], k
        continue
    assert len(chosen) == 1, (k, p)
    c = chosen[0]
    assert c['image_id'] == t[7] and c['color_compensated'] == list(t[3:6]), (k, c, t)
    assert abs(c['score'] - t[8]) < 1e-6 and max(x['score'] for x in p['candidates']) == c['score']
    for x in p['candidates']:
        for f in ('image', 'pixel', 'color', 'incidence_deg', 'range_m', 'reprojection_error_px', 'score'):
            assert f in x, f
    multi += len(p['candidates']) > 1
assert multi > 0, 'no sampled point had several candidates'
print(f'ok: provenance of 45 points matches the export ({multi} with several candidates)')
PY

# Nearest point: a point's own position finds it.
python3 - "$OUT/daemon.ply" "$URL/api/v1/sessions/$SID" <<'PY'
import json, struct, sys, urllib.request
data = open(sys.argv[1], 'rb').read()
end = data.index(b'end_header\n') + len(b'end_header\n')
rec = struct.Struct('<dddBBBIif')
for i, t in enumerate(rec.iter_unpack(data[end:])):
    if i % 50000: continue
    n = json.load(urllib.request.urlopen(f'{sys.argv[2]}/points/nearest?x={t[0]!r}&y={t[1]!r}&z={t[2]!r}'))
    assert n['distance'] < 1e-3, n
    assert [round(v, 5) for v in n['position']] == [round(v, 5) for v in t[:3]], (n, t)
print('ok: points/nearest finds sampled points at their own positions')
PY

# 2. The trajectory form of the same bundle (T_world_sensor at the image
# stamps, identity extrinsic) through PUT trajectory / extrinsic / timestamp=.
TB="$OUT/traj_bundle"
mkdir -p "$TB"
ln -s "$OUT/bundle/map.ply" "$OUT/bundle/camera.yaml" "$OUT/bundle/images" "$TB/"
python3 - "$OUT/bundle/image_poses.txt" "$TB" <<'PY'
import sys
lines = [l.split() for l in open(sys.argv[1]) if l.strip() and not l.startswith('#')]
with open(sys.argv[2] + '/trajectory.txt', 'w') as t, open(sys.argv[2] + '/images.txt', 'w') as im:
    for i, f in enumerate(lines):
        t.write(f'{i * 0.5 + 100:.3f} ' + ' '.join(f[1:]) + '\n')
        im.write(f'{i * 0.5 + 100.2:.3f} {f[0]}\n')
    t.write(f'{len(lines) * 0.5 + 100:.3f} ' + ' '.join(lines[-1][1:]) + '\n')
open(sys.argv[2] + '/extrinsic.yaml', 'w').write(
    'T_sensor_camera: [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]\n')
PY
"$L" colorize "$TB" --out "$OUT/cli_traj.ply" --no-refine --quiet
SID2=$("$L" upload "$TB" --server "$URL" --process --no-refine 2>/dev/null | tail -1)
"$L" wait "$SID2" --server "$URL" --timeout 120 2>/dev/null
"$L" export "$SID2" --out "$OUT/daemon_traj.ply" --server "$URL" 2>/dev/null
same_colors "$OUT/cli_traj.ply" "$OUT/daemon_traj.ply"
echo "ok: trajectory-form upload equals limner colorize"

# 3. With pose refinement, on a smaller bundle (refinement costs ~2 s/image).
"$L" synth --out "$OUT/small" --seed 9 --points 150000 --images 3 --quiet
"$L" colorize "$OUT/small" --out "$OUT/cli_refine.ply" --report "$OUT/cli_refine.json" --quiet
SID3=$("$L" upload "$OUT/small" --server "$URL" --process 2>/dev/null | tail -1)
"$L" wait "$SID3" --server "$URL" --timeout 180 2>/dev/null
"$L" export "$SID3" --out "$OUT/daemon_refine.ply" --server "$URL" 2>/dev/null
same_colors "$OUT/cli_refine.ply" "$OUT/daemon_refine.ply"
curl -sf "$URL/api/v1/sessions/$SID3/images" >"$OUT/refine_images.json"
check "refined poses match the CLI's" "$(python3 -c "
import json
d = json.load(open('$OUT/refine_images.json')); c = json.load(open('$OUT/cli_refine.json'))
print(all(a['T_world_camera'] == b['T_world_camera'] and a['status'] == b['status'] for a, b in zip(d['images'], c['images'])))
")"

# PCD export: binary, one row per point, same colors.
curl -sf "$URL/api/v1/sessions/$SID/export?format=pcd" -o "$OUT/daemon.pcd"
python3 - "$OUT/daemon.pcd" "$OUT/daemon.ply" <<'PY'
import struct, sys
pcd = open(sys.argv[1], 'rb').read()
end = pcd.index(b'DATA binary\n') + len(b'DATA binary\n')
n = int([l for l in pcd[:end].decode().split('\n') if l.startswith('POINTS')][0].split()[1])
ply = open(sys.argv[2], 'rb').read()
pend = ply.index(b'end_header\n') + len(b'end_header\n')
a = {t[4]: (t[3], t[5]) for t in struct.iter_unpack('<dddIIif', pcd[end:])}
b = {t[6]: ((t[3] << 16) | (t[4] << 8) | t[5], t[7]) for t in struct.iter_unpack('<dddBBBIif', ply[pend:])}
assert n == len(a) == len(b) and a == b, (n, len(a), len(b))
print(f'ok: PCD export has the same {n} points and colors')
PY
# LAS export: 1.4 format 7 + Extra Bytes, same points, colors, provenance.
curl -sf "$URL/api/v1/sessions/$SID/export?format=las" -o "$OUT/daemon.las"
python3 - "$OUT/daemon.las" "$OUT/daemon.ply" <<'PY'
import struct, sys
las = open(sys.argv[1], 'rb').read()
assert las[:4] == b'LASF' and las[24:26] == bytes([1, 4]) and las[104] == 7, las[:32]
offset, = struct.unpack_from('<I', las, 96)
record, = struct.unpack_from('<H', las, 105)
scale = struct.unpack_from('<3d', las, 131); origin = struct.unpack_from('<3d', las, 155)
n, = struct.unpack_from('<Q', las, 247)
ply = open(sys.argv[2], 'rb').read()
pend = ply.index(b'end_header\n') + len(b'end_header\n')
b = {t[6]: t for t in struct.iter_unpack('<dddBBBIif', ply[pend:])}
assert record == 48 and n == len(b) and len(las) == offset + n * record, (record, n, len(b))
for k in range(n):
    X, Y, Z = struct.unpack_from('<3i', las, offset + k * record)
    r, g, bl, si, im, sc = struct.unpack_from('<3HIif', las, offset + k * record + 30)
    p = b[si]
    assert (r, g, bl) == (p[3] * 257, p[4] * 257, p[5] * 257) and im == p[7] and sc == p[8], (k, si)
    assert abs(X * scale[0] + origin[0] - p[0]) < 6e-4 and abs(Z * scale[2] + origin[2] - p[2]) < 6e-4
print(f'ok: LAS export has the same {n} points, colors and provenance fields')
PY
# Range requests on the export (viewers fetch parts).
code=$(curl -s -o "$OUT/range.bin" -w '%{http_code}' -H 'Range: bytes=100-199' "$URL/api/v1/sessions/$SID/export")
[ "$code" = 206 ] && cmp -s "$OUT/range.bin" <(tail -c +101 "$OUT/daemon.ply" | head -c 100) ||
  fail "Range request on export: status $code"
echo "ok: export answers Range requests with 206"
curl -sf "$URL/?session=$SID" | grep -q "$SID" || fail "start page does not list the session"

# Metrics saw the work.
curl -sf "$URL/metrics" >"$OUT/metrics.txt"
grep -q 'limnerd_http_requests_total{route="PUT /api/v1/sessions/{sid}/images/{filename}",method="PUT",status="200"} 19' "$OUT/metrics.txt" ||
  fail "metrics lack the 19 image uploads: $(grep images "$OUT/metrics.txt" | head -3)"
grep -q '^limnerd_jobs{state="done"} 22' "$OUT/metrics.txt" || fail "metrics: $(grep limnerd_jobs "$OUT/metrics.txt")"
grep -q 'limnerd_http_request_duration_seconds_bucket{route="POST /api/v1/sessions",le="+Inf"} 3' "$OUT/metrics.txt" ||
  fail "no latency histogram"
echo "ok: /metrics counts requests by route and status, latencies and jobs"
echo "ok: daemon round trip"
