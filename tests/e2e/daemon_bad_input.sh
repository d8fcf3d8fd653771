#!/usr/bin/env bash
# Bad input to limnerd: each answered with the right 4xx and a JSON error
# naming the problem, no internal text, while the daemon stays up and
# another session's results are untouched.
source "$(dirname "$0")/daemon_lib.sh"
OUT="$LIMNER_TEST_OUT/daemon_bad_input"
rm -rf "$OUT" && mkdir -p "$OUT"
"$L" synth --out "$OUT/base" --seed 5 --points 20000 --images 2 --width 320 --height 256 --quiet
echo "s3cret-token" >"$OUT/token"
PORT=$(free_port)
URL="http://127.0.0.1:$PORT"
A="$URL/api/v1"
# Equal map and image limits: httplib's own limit must not pre-empt the 413.
start_daemon "$OUT/data" "$PORT" "$OUT/limnerd.log" --threads 2 --token-file "$OUT/token" \
  --max-map-mb 1 --max-image-mb 1
AUTH=(-H "Authorization: Bearer s3cret-token")

# A good session first; its export must survive everything below.
GOOD=$("$L" upload "$OUT/base" --server "$URL" --token-file "$OUT/token" --process --no-refine 2>/dev/null | tail -1)
"$L" wait "$GOOD" --server "$URL" --timeout 60 2>/dev/null
curl -sf "$A/sessions/$GOOD/export" -o "$OUT/good_before.ply"

# expect STATUS "SUBSTRING..." -- CURL-ARGS: the status, the JSON error shape,
# each substring in the message, and nothing internal in it.
expect() {
  local status="$1"; shift
  local subs=()
  while [ "$1" != "--" ]; do subs+=("$1"); shift; done
  shift
  local got
  got=$(curl -s -o "$OUT/resp.json" -w '%{http_code}' "$@")
  [ "$got" = "$status" ] || fail "expected $status, got $got for $*: $(head -c 400 "$OUT/resp.json")"
  python3 - "$OUT/resp.json" "$OUT/data" "${subs[@]}" <<'PY' || fail "bad error body for $*"
import json, sys
e = json.load(open(sys.argv[1]))['error']
assert isinstance(e['code'], str) and e['code'], e
m = e['message']
for s in sys.argv[3:]:
    assert s in m, f'message lacks {s!r}: {m}'
for leak in ('.cc:', 'check failed', sys.argv[2], 'uploads/', '.part', 'SQLite'):
    assert leak not in m, f'message leaks {leak!r}: {m}'
PY
  echo "ok: $status $(python3 -c "import json;e=json.load(open('$OUT/resp.json'))['error'];print(e['code']+': '+e['message'][:150])")"
}

# Auth: state changes need the token; reads do not.
expect 401 "Bearer" -- -X POST "$A/sessions" -d '{"name":"x"}'
expect 401 "wrong" -- -X POST "$A/sessions" -H "Authorization: Bearer nope" -d '{}'
expect 401 "" -- -X DELETE "$A/sessions/$GOOD"
curl -sf "$A/sessions" >/dev/null || fail "GET without token refused"

S=$(curl -sf "${AUTH[@]}" -X POST "$A/sessions" -d '{"name":"bad"}' | python3 -c 'import json,sys;print(json.load(sys.stdin)["id"])')
B="$A/sessions/$S"

# Maps: truncated, NaN, count beyond the body, wrong format, too large.
size=$(stat -c %s "$OUT/base/map.ply")
head -c $((size / 2)) "$OUT/base/map.ply" >"$OUT/truncated.ply"
expect 400 "map.ply" "byte" -- -X PUT "${AUTH[@]}" --data-binary @"$OUT/truncated.ply" "$B/map?format=ply"
python3 - "$OUT/base/map.ply" "$OUT/nan.ply" "$OUT/count.ply" <<'PY'
import sys, struct, re
data = bytearray(open(sys.argv[1], 'rb').read())
end = data.index(b'end_header\n') + len(b'end_header\n')
nan = bytearray(data); nan[end:end + 4] = struct.pack('<f', float('nan'))
open(sys.argv[2], 'wb').write(nan)
m = re.search(rb'element vertex (\d+)', data)
open(sys.argv[3], 'wb').write(data[:m.start(1)] + str(int(m.group(1)) + 1000).encode() + data[m.end(1):])
PY
expect 400 "map.ply" "finite" -- -X PUT "${AUTH[@]}" --data-binary @"$OUT/nan.ply" "$B/map?format=ply"
expect 400 "map.ply" -- -X PUT "${AUTH[@]}" --data-binary @"$OUT/count.ply" "$B/map?format=ply"
expect 400 "map.las" -- -X PUT "${AUTH[@]}" --data-binary @"$OUT/base/map.ply" "$B/map?format=las"
expect 400 "format" -- -X PUT "${AUTH[@]}" --data-binary @"$OUT/base/map.ply" "$B/map?format=xyz"
expect 400 "format" -- -X PUT "${AUTH[@]}" --data-binary @"$OUT/base/map.ply" "$B/map"
head -c $((2 * 1024 * 1024)) /dev/zero >"$OUT/big.bin"
expect 413 "limit" -- -X PUT "${AUTH[@]}" --data-binary @"$OUT/big.bin" "$B/map?format=ply"
expect 413 "limit" -- -X PUT "${AUTH[@]}" -H "Transfer-Encoding: chunked" --data-binary @"$OUT/big.bin" "$B/map?format=ply"
head -c $((5 * 1024 * 1024)) /dev/zero >"$OUT/big5.bin"
expect 413 "limit" -- -X PUT "${AUTH[@]}" -H "Transfer-Encoding: chunked" --data-binary @"$OUT/big5.bin" "$B/cameras/cam"
curl -sf "${AUTH[@]}" -X PUT --data-binary @"$OUT/base/map.ply" "$B/map?format=ply" >/dev/null ||
  fail "good map refused after the bad ones"
ls "$OUT/data/sessions/$S/uploads/" | grep -q . && fail "upload files left behind"

# Camera YAML: a missing field, broken syntax, a name with a path.
sed 's/^camera_matrix:/camera_matrx:/' "$OUT/base/camera.yaml" >"$OUT/bad.yaml"
expect 400 "cameras/cam.yaml" "camera_matrix" -- -X PUT "${AUTH[@]}" --data-binary @"$OUT/bad.yaml" "$B/cameras/cam"
printf 'image_width: [1, 2\n' >"$OUT/syntax.yaml"
expect 400 "cameras/cam.yaml:2" "syntax" -- -X PUT "${AUTH[@]}" --data-binary @"$OUT/syntax.yaml" "$B/cameras/cam"
expect 400 "camera name" -- -X PUT "${AUTH[@]}" --data-binary @"$OUT/base/camera.yaml" "$B/cameras/..%2F..%2Fx"

# Images: traversal, undecodable, wrong size, unknown camera, no pose.
IMG=$(ls "$OUT/base/images" | head -1)
POSE=$(awk -v f="$IMG" '$1 == f {print $2","$3","$4","$5","$6","$7","$8}' "$OUT/base/image_poses.txt")
expect 400 "file name" -- -X PUT "${AUTH[@]}" --data-binary @"$OUT/base/images/$IMG" "$B/images/..%2F..%2Fcatalog.sqlite?pose=$POSE"
expect 400 "file name" -- --path-as-is -X PUT "${AUTH[@]}" --data-binary @"$OUT/base/images/$IMG" "$B/images/../../x.png?pose=$POSE"
echo "not a png" >"$OUT/junk.png"
expect 400 "images/junk.png" "decode" -- -X PUT "${AUTH[@]}" --data-binary @"$OUT/junk.png" "$B/images/junk.png?pose=$POSE"
# A 60-byte PNG whose header declares 40000 x 40000 pixels (issue 18 #15):
# OpenCV's size assertion escaped as a 500.
python3 - "$OUT/bomb.png" <<'PY'
import struct, sys, zlib
def chunk(kind, data):
    return struct.pack('>I', len(data)) + kind + data + struct.pack('>I', zlib.crc32(kind + data))
png = b'\x89PNG\r\n\x1a\n' + chunk(b'IHDR', struct.pack('>IIBBBBB', 40000, 40000, 8, 2, 0, 0, 0))
png += chunk(b'IDAT', zlib.compress(b'\0' * 16)) + chunk(b'IEND', b'')
open(sys.argv[1], 'wb').write(png)
PY
expect 400 "images/bomb.png" "2^30 pixels" -- -X PUT "${AUTH[@]}" --data-binary @"$OUT/bomb.png" "$B/images/bomb.png?pose=$POSE"
python3 - "$OUT/small.png" <<'PY'
import sys, zlib, struct
def chunk(t, d): return struct.pack('>I', len(d)) + t + d + struct.pack('>I', zlib.crc32(t + d))
raw = b''.join(b'\x00' + b'\x80' * 10 for _ in range(10))
open(sys.argv[1], 'wb').write(b'\x89PNG\r\n\x1a\n' + chunk(b'IHDR', struct.pack('>IIBBBBB', 10, 10, 8, 0, 0, 0, 0))
    + chunk(b'IDAT', zlib.compress(raw)) + chunk(b'IEND', b''))
PY
# Before any camera exists only decoding can be checked: the size mismatch
# surfaces at job time as a failed job, and the session goes on without it.
curl -sf "${AUTH[@]}" -X PUT --data-binary @"$OUT/small.png" "$B/images/small.png?pose=$POSE" >/dev/null ||
  fail "decodable image refused before its camera is known"
curl -sf "${AUTH[@]}" -X PUT --data-binary @"$OUT/base/camera.yaml" "$B/cameras/cam" >/dev/null || fail "camera refused"
expect 400 "images/small2.png" "10x10" "320x256" -- -X PUT "${AUTH[@]}" --data-binary @"$OUT/small.png" "$B/images/small2.png?pose=$POSE"
expect 400 "unknown camera" -- -X PUT "${AUTH[@]}" --data-binary @"$OUT/base/images/$IMG" "$B/images/$IMG?camera=nope&pose=$POSE"
expect 400 "pose" -- -X PUT "${AUTH[@]}" --data-binary @"$OUT/base/images/$IMG" "$B/images/$IMG"
expect 400 "pose" -- -X PUT "${AUTH[@]}" --data-binary @"$OUT/base/images/$IMG" "$B/images/$IMG?pose=1,2,3"
curl -sf "${AUTH[@]}" -X PUT --data-binary @"$OUT/base/images/$IMG" "$B/images/$IMG?pose=$POSE" >/dev/null || fail "good image refused"

# Process: bad JSON and fields; then a run with one failing image.
expect 400 "JSON" -- -X POST "${AUTH[@]}" -d '{"refine": fals' "$B/process"
expect 400 "refine" -- -X POST "${AUTH[@]}" -d '{"refine": "yes"}' "$B/process"
expect 400 "merge" -- -X POST "${AUTH[@]}" -d '{"merge": "median"}' "$B/process"
expect 404 "not found" -- -X POST "${AUTH[@]}" -d '{}' "$A/sessions/0000000000000000/process"
code=$(curl -s -o "$OUT/resp.json" -w '%{http_code}' "${AUTH[@]}" -X POST -d '{"refine": false}' "$B/process")
[ "$code" = 202 ] || fail "process: $code $(cat "$OUT/resp.json")"
expect 409 "processing" -- -X PUT "${AUTH[@]}" --data-binary @"$OUT/base/map.ply" "$B/map?format=ply"
"$L" wait "$S" --server "$URL" --timeout 60 2>/dev/null
curl -sf "$B/jobs" >"$OUT/jobs.json"
check "the wrong-size image's job failed naming the problem" "$(json "$OUT/jobs.json" "
[x for x in j['jobs'] if x.get('image') == 'small.png'][0]['state'] == 'failed' and
'10x10' in [x for x in j['jobs'] if x.get('image') == 'small.png'][0]['error'] and
'.cc:' not in [x for x in j['jobs'] if x.get('image') == 'small.png'][0]['error']")"
check "the other image and the merge succeeded" "$(json "$OUT/jobs.json" "
sorted(x['state'] for x in j['jobs']) == ['done', 'done', 'failed']")"
curl -sf "$B/images" >"$OUT/images.json"
check "report lists the failed image as failed" "$(json "$OUT/images.json" "
[i['status'] for i in j['images']] == ['failed', 'coarse'] and j['colored'] > 0")"

# Unknown sessions, points and query parameters.
expect 404 "not found" -- "$A/sessions/0000000000000000"
expect 404 "not found" -- "$A/sessions/0000000000000000/images"
expect 404 "not found" -- "$A/sessions/0000000000000000/export"
expect 404 "not found" -- -X PUT "${AUTH[@]}" --data-binary @"$OUT/junk.png" "$A/sessions/0000000000000000/images/a.png?pose=$POSE"
expect 404 "no route" -- "$A/nothing/here"
expect 404 "point 99999999" -- "$B/points/99999999/provenance"
expect 400 "source_index" -- "$B/points/-1/provenance"
expect 400 "'x'" -- "$B/points/nearest?y=1&z=2"
expect 400 "finite" -- "$B/points/nearest?x=nan&y=1&z=2"
expect 400 "format" -- "$B/export?format=xyz"

# CORS preflight, without a token.
curl -s -D "$OUT/options.txt" -o /dev/null -X OPTIONS -H "Origin: http://example.org" \
  -H "Access-Control-Request-Method: PUT" "$B/map"
grep -q "^HTTP/1.1 204" "$OUT/options.txt" || fail "OPTIONS: $(head -1 "$OUT/options.txt")"
grep -qi "^Access-Control-Allow-Origin: \*" "$OUT/options.txt" || fail "no CORS origin header"
grep -qi "^Access-Control-Allow-Headers:.*Authorization" "$OUT/options.txt" || fail "no CORS headers"
echo "ok: CORS preflight"

# Ranges on the good session's export: one range 206, a suffix, several
# (served whole, 200), one past the end 416 with the size; malformed ones 416
# with a JSON error of their own (not a previous request's id).
SIZE=$(stat -c %s "$OUT/good_before.ply")
EX="$A/sessions/$GOOD/export"
range() { curl -s -D "$OUT/range.h" -o "$OUT/range.b" -w '%{http_code}' -H "Range: $1" "$EX"; }
[ "$(range bytes=0-9)" = 206 ] && grep -qi "^Content-Range: bytes 0-9/$SIZE" "$OUT/range.h" &&
  [ "$(stat -c %s "$OUT/range.b")" = 10 ] || fail "Range 0-9: $(cat "$OUT/range.h")"
[ "$(range bytes=-16)" = 206 ] && cmp -s "$OUT/range.b" <(tail -c 16 "$OUT/good_before.ply") ||
  fail "suffix Range: $(cat "$OUT/range.h")"
[ "$(range bytes=0-1,5-9)" = 200 ] && cmp -s "$OUT/range.b" "$OUT/good_before.ply" ||
  fail "multi-range: $(cat "$OUT/range.h")"
[ "$(range bytes=$((SIZE + 5))-)" = 416 ] && grep -qi "^Content-Range: bytes \*/$SIZE" "$OUT/range.h" ||
  fail "Range past the end: $(cat "$OUT/range.h")"
echo "ok: Range 206 / suffix / several / past the end"
expect 416 "lies outside" "$SIZE" -- -H "Range: bytes=$((SIZE + 5))-" "$EX"
expect 416 "malformed Range" "bytes=abc" -- -H "Range: bytes=abc" "$EX"
expect 416 "malformed Range" -- -H "Range: items=0-5" "$EX"
rid1=$(curl -s -H "Range: bytes=abc" "$EX" | python3 -c 'import json,sys;print(json.load(sys.stdin)["error"]["request_id"])')
rid2=$(curl -s -H "Range: bytes=abc" "$EX" | python3 -c 'import json,sys;print(json.load(sys.stdin)["error"]["request_id"])')
[ -n "$rid1" ] && [ "$rid1" != "$rid2" ] || fail "malformed Range requests share request id $rid1"
sleep 0.2
grep "rid=$rid2 " "$OUT/limnerd.log" | grep -q 'route="refused by the HTTP parser" status=416' ||
  fail "malformed Range logged as: $(grep "rid=$rid2 " "$OUT/limnerd.log")"
# A JSON answer is never cut by a Range.
curl -s -H "Range: bytes=0-5" "$A/sessions/$GOOD" | python3 -c 'import json,sys; json.load(sys.stdin)' ||
  fail "a Range request cut a JSON answer"
NODE=$(curl -s -o "$OUT/node.bin" -w '%{size_download}' "$A/sessions/$GOOD/tiles/nodes/0-0-0-0.bin")
[ "$(curl -s -o /dev/null -w '%{http_code}' -H "Range: bytes=$NODE-" "$A/sessions/$GOOD/tiles/nodes/0-0-0-0.bin")" = 416 ] ||
  fail "node Range past the end not 416"
echo "ok: Range errors are 416 with their own request id and log line; JSON never cut"

# Node keys have one spelling (issue 18 #6): other spellings of the root were
# served and each wrote a node file of its own, filling the disk through
# unauthenticated GETs.
NODES_DIR="$OUT/data/sessions/$GOOD/store/nodes"
before=$(ls "$NODES_DIR" 2>/dev/null | wc -l)
for key in 00-0-0-0 0-0-0-0-7 4294967296-0-0-0 0-00-0-0 +0-0-0-0 0-0-0--0 0-0-0; do
  expect 400 "D-X-Y-Z" -- "$A/sessions/$GOOD/tiles/nodes/$key.bin"
done
expect 400 "D-X-Y-Z" -- "$A/sessions/$GOOD/tiles/hierarchy/00-0-0-0.bin"
[ "$(ls "$NODES_DIR" 2>/dev/null | wc -l)" = "$before" ] || fail "a non-canonical node key wrote a node file"
[ "$(curl -s -o /dev/null -w '%{http_code}' "$A/sessions/$GOOD/tiles/nodes/0-0-0-0.bin")" = 200 ] ||
  fail "the canonical root key is not served"
echo "ok: non-canonical node keys are 400 and write nothing"

# The first exports of a format, asked by 8 clients at once (issue 18 #9):
# they shared one temporary name, so most got 400 and one LAS came back
# empty. Each must get the whole file, the same bytes.
for fmt in pcd las; do
  pids=()
  for i in 1 2 3 4 5 6 7 8; do
    curl -s -o "$OUT/export$i.$fmt" -w '%{http_code}' "$A/sessions/$GOOD/export?format=$fmt" >"$OUT/export$i.$fmt.code" &
    pids+=($!)
  done
  wait "${pids[@]}"  # not a bare wait: the daemon runs in the background too
  for i in 1 2 3 4 5 6 7 8; do
    [ "$(cat "$OUT/export$i.$fmt.code")" = 200 ] || fail "concurrent $fmt export $i: $(cat "$OUT/export$i.$fmt.code") $(head -c 300 "$OUT/export$i.$fmt")"
    cmp -s "$OUT/export1.$fmt" "$OUT/export$i.$fmt" || fail "concurrent $fmt exports differ"
  done
  [ -s "$OUT/export1.$fmt" ] || fail "concurrent $fmt export is empty"
done
ls "$OUT/data/sessions/$GOOD/runs/"*/ | grep -q '\.tmp' && fail "export temporaries left behind"
echo "ok: 8 concurrent first exports of pcd and las each get the same whole file"

# Methods no route takes: 405 at once (PATCH without a body must not wait for one).
expect 405 "PATCH" -- -X PATCH --max-time 5 "$A/sessions"
curl -s -D "$OUT/patch.h" -o /dev/null -X PATCH --max-time 5 -d '{}' "$A/sessions"
grep -qi "^Allow: POST, GET, HEAD, OPTIONS" "$OUT/patch.h" || fail "405 Allow: $(cat "$OUT/patch.h")"
# Unmatched PATCH: 404. A POST without a length where no route takes POST:
# answered at once, not after the read timeout.
expect 404 "no route" -- -X PATCH --max-time 5 "$A/nope"
code=$(curl -s -o /dev/null -w '%{http_code}' --max-time 5 -X POST "${AUTH[@]}" "$A/sessions/$GOOD")
[ "$code" = 405 ] || fail "POST to a GET/DELETE path: $code"
# A malformed request on a served path stays 400 (not 405).
expect 400 "malformed" -- "$A/sessions?a=1?b=2"
# Bytes that are not UTF-8, in a header or a path, quoted in the error
# message: the daemon must answer (they used to abort it).
code=$(curl -s -o /dev/null -w '%{http_code}' -H $'Range: bytes=\xff' "$URL/healthz")
[ "$code" = 416 ] || fail "Range with a non-UTF-8 byte: $code"
code=$(curl -s -o /dev/null -w '%{http_code}' "$URL/%ff")
[ "$code" = 404 ] || fail "non-UTF-8 path: $code"
# /api/v1/sessions/ + 282 letters puts the two bytes of the é at 299-300,
# across the 300-byte cut the message makes.
long="$A/sessions/$(printf 'a%.0s' $(seq 1 282))%C3%A9/process"
code=$(curl -s -o /dev/null -w '%{http_code}' "$long")
[ "$code" = 405 ] || fail "a path cut inside a UTF-8 character: $code"
kill -0 "$DAEMON_PID" || fail "limnerd died on non-UTF-8 input"
curl -sf "$URL/healthz" >/dev/null || fail "healthz after non-UTF-8 input"
echo "ok: non-UTF-8 header and paths answered; the daemon stays up"
# A served path asked with a method it does not take: 405 naming the ones it does.
expect 405 "PUT is not allowed" "GET, HEAD, DELETE" -- -X PUT "${AUTH[@]}" -d '{}' "$A/sessions/$GOOD"
expect 405 "GET, HEAD" -- -X POST "${AUTH[@]}" -d '{}' "$A/sessions/$GOOD/jobs"

# The bearer scheme is case-insensitive; the token is not.
curl -sf -H "Authorization: bearer s3cret-token" -X POST "$A/sessions" -d '{"name":"lower"}' \
  -o "$OUT/lower.json" || fail "lower-case bearer scheme refused"
expect 401 "wrong" -- -X POST "$A/sessions" -H "Authorization: bearer S3CRET-TOKEN" -d '{}'

# Map uploads racing on one session: each refused (400 bad map / 409 busy),
# none half-done; the map stays, and the session still processes.
S2=$(json "$OUT/lower.json" "j['id']")
curl -sf "${AUTH[@]}" -X PUT --data-binary @"$OUT/base/map.ply" "$A/sessions/$S2/map?format=ply" >/dev/null ||
  fail "map refused"
printf 'zz' >"$OUT/zz.ply"
racers=()
for i in $(seq 1 24); do
  curl -s -o /dev/null -w '%{http_code}\n' "${AUTH[@]}" -X PUT --data-binary @"$OUT/zz.ply" \
    "$A/sessions/$S2/map?format=ply" >>"$OUT/race.txt" &
  racers+=($!)
done
wait "${racers[@]}"  # not the daemon
check "racing bad map uploads: only 400 / 409 ($(sort "$OUT/race.txt" | uniq -c | tr '\n' ' '))" \
  "set(open('$OUT/race.txt').read().split()) <= {'400', '409'}"
[ -f "$OUT/data/sessions/$S2/map.ply" ] || fail "the racing uploads removed the session's map"
check "the session keeps its map's points" \
  "$(curl -s "$A/sessions/$S2" | python3 -c 'import json,sys; print(json.load(sys.stdin)["points"])') == 20219"
curl -sf "${AUTH[@]}" -X DELETE "$A/sessions/$S2" >/dev/null || fail "delete $S2"

# Posed and timestamped images mixed (issue 18 #21): the error named a posed
# image as having "neither pose nor timestamp". It names both now.
curl -sf "${AUTH[@]}" -X PUT --data-binary @"$OUT/base/images/$IMG" "$B/images/stamped.png?timestamp=1.5" >/dev/null ||
  fail "upload of a timestamped image"
expect 400 "a pose but no timestamp" "image 'stamped.png' has no pose" -- -X POST "${AUTH[@]}" -d '{}' "$B/process"

# DELETE cancels; the good session and the daemon are untouched.
curl -sf "${AUTH[@]}" -X DELETE "$B" >/dev/null || fail "delete failed"
expect 404 "not found" -- "$B"
[ ! -e "$OUT/data/sessions/$S" ] || fail "deleted session's directory remains"
kill -0 "$DAEMON_PID" || fail "limnerd died"
curl -sf "$URL/healthz" >/dev/null || fail "healthz after bad input"
curl -sf "$A/sessions/$GOOD/export" -o "$OUT/good_after.ply"
cmp "$OUT/good_before.ply" "$OUT/good_after.ply" || fail "the good session's export changed"
grep -q 'rid=.* status=413' "$OUT/limnerd.log" || fail "no request log lines with ids"
echo "ok: every bad input answered with its 4xx; daemon up, other session untouched"
