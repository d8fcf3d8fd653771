#!/usr/bin/env bash
# The web viewer end to end: upload a synthetic bundle to limnerd, process
# it, wait; then the tile routes over HTTP (hierarchy, nodes in every mode,
# ETag / 304, gzip, Range, errors, the crop), and headless Chromium on the
# viewer (tests/browser/viewer_test.mjs: colored canvas, provenance panel,
# color modes, measurement; screenshots in $LIMNER_TEST_OUT/viewer).
source "$(dirname "$0")/daemon_lib.sh"
OUT="$LIMNER_TEST_OUT/viewer"
rm -rf "$OUT" && mkdir -p "$OUT"
# LIMNER_WEB_DIST: a viewer built elsewhere (web/build.mjs, LIMNER_WEB_OUT).
WEB_DIST="${LIMNER_WEB_DIST:-$LIMNER_ROOT/web/dist}"
[ -f "$WEB_DIST/index.html" ] || (cd "$LIMNER_ROOT/web" && npm ci --no-audit --no-fund && npm run build) >"$OUT/web_build.log" 2>&1 ||
  { cat "$OUT/web_build.log"; fail "web build failed"; }
[ -d "$LIMNER_ROOT/tests/browser/node_modules/playwright-core" ] ||
  (cd "$LIMNER_ROOT/tests/browser" && npm ci --no-audit --no-fund) >"$OUT/npm_browser.log" 2>&1 ||
  { cat "$OUT/npm_browser.log"; fail "npm ci in tests/browser failed"; }

"$L" synth --out "$OUT/bundle" --points 200000 --images 6 --quiet
PORT=$(free_port)
URL="http://127.0.0.1:$PORT"
API="$URL/api/v1"
start_daemon "$OUT/data" "$PORT" "$OUT/limnerd.log" --threads 2 --web-dir "$WEB_DIST"
SID=$("$L" upload "$OUT/bundle" --server "$URL" --process --no-refine 2>"$OUT/upload.err" | tail -1)
[[ "$SID" =~ ^[0-9a-f]{16}$ ]] || { cat "$OUT/upload.err"; fail "upload printed '$SID' as the session id"; }
"$L" wait "$SID" --server "$URL" --timeout 300 2>/dev/null
echo "ok: session $SID processed"

code=$(curl -s -o "$OUT/hierarchy.json" -w '%{http_code}' "$API/sessions/$SID/tiles/hierarchy.json")
[ "$code" = 200 ] || fail "GET tiles/hierarchy.json after processing: $code $(cat "$OUT/hierarchy.json") (the daemon must leave the session's tile store in DATA/sessions/SID/store)"

# Tile routes over HTTP.
python3 - "$OUT/hierarchy.json" "$API/sessions/$SID" "$OUT" <<'PY'
import gzip, json, struct, sys, urllib.request, urllib.error
h = json.load(open(sys.argv[1]))
base, out = sys.argv[2], sys.argv[3]
def get(path, headers={}):
    req = urllib.request.Request(base + path, headers=headers)
    try:
        with urllib.request.urlopen(req) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()
nodes = {n['key']: n for n in h['nodes']}
assert h['format'] == 1 and h['points'] > 100000, (h['format'], h['points'])
assert h['colored_tiles'] > 0, 'no colored tiles after processing'
g = h['geometry']
assert g['cube_size'] > 0 and abs(g['spacing'] - g['cube_size'] / g['grid']) < 1e-9, g
for n in nodes.values():
    for c in n['children']:
        assert c in nodes and int(c.split('-')[0]) == int(n['key'].split('-')[0]) + 1, (n['key'], c)
assert sum(n['points'] for n in nodes.values()) == h['points'], 'nodes do not add up to the map'
print(f"ok: hierarchy: {len(nodes)} nodes, {h['points']} points, {h['colored_tiles']}/{h['tiles']} tiles colored")

def decode(body):
    assert body[:4] == b'LMN1', body[:4]
    n, flags, hb = struct.unpack_from('<3I', body, 4)
    origin, scale = struct.unpack_from('<3d', body, 16), struct.unpack_from('<d', body, 40)[0]
    pad = lambda k: (k + 3) & ~3
    o = hb; q = struct.unpack_from(f'<{3*n}H', body, o); o += pad(6 * n)
    rgb = body[o:o + 3 * n]; o += pad(3 * n)
    img = struct.unpack_from(f'<{n}H', body, o); o += pad(2 * n)
    score = body[o:o + n]; o += pad(n)
    idx = struct.unpack_from(f'<{n}I', body, o); o += 4 * n
    assert o == len(body), (o, len(body))
    return n, origin, scale, q, rgb, img, score, idx

key = max(nodes.values(), key=lambda n: n['points'])['key']
status, hd, body = get(f'/tiles/nodes/{key}.bin')
assert status == 200 and hd['Cache-Control'] == 'no-cache' and hd['ETag'].startswith('"'), (status, hd)
n, origin, scale, q, rgb, img, score, idx = decode(body)
assert n == nodes[key]['points'], (n, nodes[key]['points'])
b = nodes[key]['bounds']
for i in range(0, n, 97):
    p = [origin[a] + q[3 * i + a] * scale for a in range(3)]
    assert all(b[a] - 2 * scale <= p[a] <= b[a + 3] + 2 * scale for a in range(3)), (p, b)
colored = sum(1 for v in img if v != 0xFFFF)
assert colored > 0 and len(set(idx)) == n, (colored, len(set(idx)))
print(f'ok: node {key}: {n} points inside its bounds, {colored} colored, distinct source_index')
etag = hd['ETag']
status, hd2, _ = get(f'/tiles/nodes/{key}.bin', {'If-None-Match': etag})
assert status == 304, status
status, hd3, _ = get(f"/tiles/nodes/{key}.bin?v={nodes[key]['version']}")
assert status == 200 and 'immutable' in hd3['Cache-Control'], hd3
print('ok: ETag -> 304; ?v=<version> is cached as immutable')
status, hz, zbody = get(f'/tiles/nodes/{key}.bin', {'Accept-Encoding': 'gzip'})
if hz.get('Content-Encoding') == 'gzip':
    assert gzip.decompress(zbody) == body and len(zbody) < len(body)
    print(f'ok: gzip {len(zbody)} of {len(body)} bytes')
status, hr, part = get(f'/tiles/nodes/{key}.bin', {'Range': 'bytes=64-191', 'Accept-Encoding': 'gzip'})
assert status == 206 and part == body[64:192] and 'Content-Encoding' not in hr, (status, hr)
print('ok: Range -> 206 with the identity bytes')
# Modes: on the coarse nodes (they span every tile, so overlapping views).
diff = {'first': 0, 'mean': 0}
for k in [n for n in nodes if int(n.split('-')[0]) <= 1]:
    got = {}
    for mode in ('reliability', 'first', 'mean'):
        status, hm, mb = get(f'/tiles/nodes/{k}.bin?mode={mode}')
        assert status == 200, (k, mode, status)
        got[mode] = (hm['ETag'], decode(mb))
    assert len({e for e, _ in got.values()}) == 3, 'modes share an ETag'
    assert got['reliability'][1][7] == got['mean'][1][7] == got['first'][1][7], 'modes list different points'
    for m in diff:
        diff[m] += sum(1 for a, b in zip(got['reliability'][1][4], got[m][1][4]) if a != b)
assert diff['first'] > 0 and diff['mean'] > 0, f'other modes give the reliability colors: {diff}'
print(f'ok: modes reliability/first/mean: distinct ETags, same points; color bytes differing from reliability: {diff}')
for path, want in ((f'/tiles/nodes/99-0-0-0.bin', 404), (f'/tiles/nodes/{key}.bin?mode=best', 400),
                   (f'/tiles/nodes/a-b.bin', 400)):
    status, _, eb = get(path)
    assert status == want and 'error' in json.loads(eb), (path, status, eb)
print('ok: unknown node 404, bad mode 400, bad key 400 (JSON errors)')

# Hierarchy chunks (what the viewer loads): followed through their proxies
# from 0-0-0-0 they give back every node of hierarchy.json.
def decode_chunk(body, root):
    assert body[:4] == b'LMH1', body[:4]
    n, rb, hb = struct.unpack_from('<3I', body, 4)
    assert (rb, hb) == (40, 88) and len(body) == hb + n * rb, (rb, hb, len(body))
    head = {'points': struct.unpack_from('<Q', body, 64)[0], 'nodes': struct.unpack_from('<I', body, 72)[0]}
    keys, recs = [tuple(map(int, root.split('-')))], []
    for i in range(n):
        t, mask, pts, ver = struct.unpack_from('<BBxxIQ', body, hb + i * rb)
        bounds = struct.unpack_from('<6f', body, hb + i * rb + 16)
        d, x, y, z = keys[i]
        recs.append({'key': f'{d}-{x}-{y}-{z}', 'type': t, 'mask': mask, 'points': pts,
                     'version': f'{ver:016x}', 'bounds': bounds})
        if t == 0:
            keys += [(d + 1, 2 * x + (c >> 2 & 1), 2 * y + (c >> 1 & 1), 2 * z + (c & 1))
                     for c in range(8) if mask >> c & 1]
    assert len(keys) == n, (len(keys), n)
    return head, recs
seen, todo, chunk_bytes = {}, ['0-0-0-0'], 0
while todo:
    root = todo.pop()
    status, hc, body = get(f'/tiles/hierarchy/{root}.bin')
    assert status == 200 and hc['Cache-Control'] == 'no-cache', (root, status, hc)
    chunk_bytes += len(body)
    head, recs = decode_chunk(body, root)
    assert head['points'] == h['points'] and head['nodes'] == len(nodes), head
    for r in recs:
        w = nodes[r['key']]
        assert (r['points'], r['version'], bin(r['mask']).count('1')) == (w['points'], w['version'], len(w['children'])), (r, w)
        o = g['cube_origin']
        assert all(abs(r['bounds'][a] + o[a % 3] - w['bounds'][a]) < 1e-2 for a in range(6)), (r, w)
        seen[r['key']] = r
        if r['type'] == 2 and r['key'] != root:
            todo.append(r['key'])
assert set(seen) == set(nodes), (len(seen), len(nodes))
status, hc, _ = get('/tiles/hierarchy/0-0-0-0.bin')
status, _, _ = get('/tiles/hierarchy/0-0-0-0.bin', {'If-None-Match': hc['ETag']})
assert status == 304, status
for path, want in (('/tiles/hierarchy/1-0-0-0.bin', 404), ('/tiles/hierarchy/99-0-0-0.bin', 404),
                   ('/tiles/hierarchy/x-y.bin', 400)):
    status, _, eb = get(path)
    assert status == want and 'error' in json.loads(eb), (path, status, eb)
print(f'ok: hierarchy chunks: {len(seen)} nodes in {chunk_bytes} bytes match hierarchy.json; ETag -> 304; non-root 404, bad key 400')

# The Potree 2.0 layout: metadata, hierarchy.bin read as Potree reads it
# (names r + octants), octree.bin by Range, one node at a time.
status, _, mb = get('/potree/metadata.json')
assert status == 200, status
meta = json.loads(mb)
assert meta['version'] == '2.0' and meta['points'] == h['points'], meta
status, _, hb = get('/potree/hierarchy.bin')
assert status == 200 and len(hb) % 22 == 0, (status, len(hb))
potree = {}
def read_chunk(at, size, name):
    names = [name]
    for i in range(size // 22):
        t, mask, pts, off, sz = struct.unpack_from('<BBIqq', hb, at + 22 * i)
        if t == 2:
            read_chunk(off, sz, names[i]); continue
        potree[names[i]] = (pts, off, sz)
        names += [names[i] + str(c) for c in range(8) if mask >> c & 1]
read_chunk(0, meta['hierarchy']['firstChunkSize'], 'r')
assert len(potree) == len(nodes) and sum(p[0] for p in potree.values()) == h['points'], len(potree)
pts, off, sz = potree['r']
status, _, ob = get('/potree/octree.bin', {'Range': f'bytes={off}-{off + sz - 1}'})
assert status == 206 and len(ob) == sz == 18 * nodes['0-0-0-0']['points'], (status, len(ob), sz)
lo, hi = meta['boundingBox']['min'], meta['boundingBox']['max']
for i in range(0, pts, 53):
    xyz = struct.unpack_from('<3i', ob, 18 * i)
    p = [meta['offset'][a] + xyz[a] * meta['scale'][a] for a in range(3)]
    assert all(lo[a] - 1e-3 <= p[a] <= hi[a] + 1e-3 for a in range(3)), (p, lo, hi)
print(f'ok: potree 2.0 layout: {len(potree)} nodes in hierarchy.bin ({len(hb)} bytes), root node by Range ({sz} bytes) inside the bounding box')
open(out + '/node_key', 'w').write(key)
PY
# The crop endpoint: a PNG of the requested size with the pixel marked.
IMG=$(ls "$OUT/bundle/images" | head -1)
curl -sf -o "$OUT/crop.png" "$API/sessions/$SID/images/$IMG/crop?u=100.5&v=200&size=40&zoom=4" ||
  fail "crop of $IMG failed"
python3 - "$OUT/crop.png" <<'PY'
import struct, sys
b = open(sys.argv[1], 'rb').read()
assert b[:8] == b'\x89PNG\r\n\x1a\n', b[:8]
w, h = struct.unpack('>II', b[16:24])
assert (w, h) == (160, 160), (w, h)
print(f'ok: crop is a {w}x{h} PNG')
PY
code=$(curl -s -o /dev/null -w '%{http_code}' "$API/sessions/$SID/images/nope.png/crop?u=1&v=1")
[ "$code" = 404 ] || fail "crop of an unknown image: $code"
code=$(curl -s -o /dev/null -w '%{http_code}' "$API/sessions/$SID/images/$IMG/crop?u=abc&v=1")
[ "$code" = 400 ] || fail "crop with a bad u: $code"
EMPTY=$(curl -sf -X POST "$API/sessions" -d '{"name":"empty"}' | python3 -c 'import json,sys; print(json.load(sys.stdin)["id"])')
curl -s "$API/sessions/$EMPTY/tiles/hierarchy.json" | grep -q '"session has no tile store yet"' ||
  fail "a session without a store must answer 404 'session has no tile store yet'"
echo "ok: crop 404/400; a session without a store answers 404 JSON"

# The page: the viewer is served at / and names the session.
# (To a file: grep -q in a pipe would stop reading early and fail curl under pipefail.)
curl -sf -o "$OUT/index.html" "$URL/?session=$SID" || fail "GET / failed"
grep -q "limner-session\" content=\"$SID\"" "$OUT/index.html" || fail "/ does not serve the viewer"
curl -sf -o /dev/null "$URL/assets/viewer.js" || fail "/assets/viewer.js missing"

(cd "$LIMNER_ROOT/tests/browser" && node viewer_test.mjs "$URL" "$SID" "$OUT") || fail "browser test failed"
echo "ok: viewer"
