#!/usr/bin/env bash
# Bad input to `limner colorize`: a clear error naming the file and the
# line / byte / field, a non-zero exit code, and nothing written.
source "$(dirname "$0")/lib.sh"
OUT="$LIMNER_TEST_OUT/bad_input"
rm -rf "$OUT" && mkdir -p "$OUT"
L="$LIMNER_BIN/limner"
"$L" synth --out "$OUT/base" --seed 5 --points 20000 --images 2 --width 320 --height 256 --quiet

# expect_failure NAME EXPECTED-SUBSTRING... : runs colorize on $OUT/NAME.
expect_failure() {
  local name="$1"; shift
  local err="$OUT/$name.stderr"
  if "$L" colorize "$OUT/$name" --out "$OUT/$name.ply" --report "$OUT/$name.json" --quiet \
      2>"$err" >/dev/null; then
    fail "$name: colorize succeeded on bad input"
  fi
  for s in "$@"; do grep -qF -- "$s" "$err" || fail "$name: error lacks '$s': $(cat "$err")"; done
  [ ! -e "$OUT/$name.ply" ] || fail "$name: output written despite the error"
  [ ! -e "$OUT/$name.json" ] || fail "$name: report written despite the error"
  ls "$OUT" | grep -q '\.tmp' && fail "$name: temporary file left behind"
  echo "ok: $name -> $(head -c 200 "$err")"
}
variant() { rm -rf "$OUT/$1"; cp -r "$OUT/base" "$OUT/$1"; }

variant truncated_map
size=$(stat -c %s "$OUT/truncated_map/map.ply")
truncate -s $((size / 2)) "$OUT/truncated_map/map.ply"
expect_failure truncated_map "map.ply" "byte"

variant nan_map
python3 - "$OUT/nan_map/map.ply" <<'PY'
import sys, struct
p = sys.argv[1]
data = bytearray(open(p, 'rb').read())
end = data.index(b'end_header\n') + len(b'end_header\n')
data[end:end + 4] = struct.pack('<f', float('nan'))  # x of the first point
open(p, 'wb').write(data)
PY
expect_failure nan_map "map.ply" "NaN"

variant count_map
python3 - "$OUT/count_map/map.ply" <<'PY'
import sys, re
p = sys.argv[1]
data = open(p, 'rb').read()
m = re.search(rb'element vertex (\d+)', data)
n = int(m.group(1))
data = data[:m.start(1)] + str(n + 1000).encode() + data[m.end(1):]
open(p, 'wb').write(data)
PY
expect_failure count_map "map.ply"

variant bad_yaml
sed -i 's/^camera_matrix:/camera_matrx:/' "$OUT/bad_yaml/camera.yaml"
expect_failure bad_yaml "camera.yaml" "camera_matrix"

variant bad_yaml_syntax
printf 'image_width: [1, 2\n' >"$OUT/bad_yaml_syntax/camera.yaml"
expect_failure bad_yaml_syntax "camera.yaml:2:" "syntax"

variant bad_pose_line
sed -i '$ s/ [^ ]*$//' "$OUT/bad_pose_line/image_poses.txt"
expect_failure bad_pose_line "image_poses.txt" ":"

variant missing_image
rm "$OUT/missing_image/images/"*0001.png
expect_failure missing_image "0001.png"

variant undecodable_image
img=$(ls "$OUT/undecodable_image/images/" | head -1)
echo "not a png" >"$OUT/undecodable_image/images/$img"
expect_failure undecodable_image "$img" "decode"

variant wrong_size_image
img=$(ls "$OUT/wrong_size_image/images/" | head -1)
python3 - "$OUT/wrong_size_image/images/$img" <<'PY'
import sys, zlib, struct
# A valid 10x10 gray PNG, written without external libraries.
def chunk(t, d): return struct.pack('>I', len(d)) + t + d + struct.pack('>I', zlib.crc32(t + d))
raw = b''.join(b'\x00' + b'\x80' * 10 for _ in range(10))
png = b'\x89PNG\r\n\x1a\n' + chunk(b'IHDR', struct.pack('>IIBBBBB', 10, 10, 8, 0, 0, 0, 0)) \
      + chunk(b'IDAT', zlib.compress(raw)) + chunk(b'IEND', b'')
open(sys.argv[1], 'wb').write(png)
PY
expect_failure wrong_size_image "$img" "10x10"

variant no_map
rm "$OUT/no_map/map.ply"
expect_failure no_map "map"

echo "ok: every bad input rejected with a clear error"
