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
  # The input's file and line, not the source's.
  grep -qE 'check failed|\.cc:[0-9]' "$err" && fail "$name: error shows internals: $(cat "$err")"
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

# A coordinate the int32 tile grid cannot hold (issue 18 #16): it was
# accepted and the point silently moved. Refused with the point's index.
variant far_map
python3 - "$OUT/far_map/map.ply" <<'PY'
import sys, struct
p = sys.argv[1]
data = bytearray(open(p, 'rb').read())
end = data.index(b'end_header\n') + len(b'end_header\n')
data[end:end + 4] = struct.pack('<f', 5e13)  # x of the first point
open(p, 'wb').write(data)
PY
expect_failure far_map "map.ply" "point 0" "tile grid"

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

# An ascii PCD map with a word where a number belongs: PCL alone would read
# it as 0.
variant word_in_pcd
python3 - "$OUT/word_in_pcd" <<'PY'
import os, struct, sys
d = sys.argv[1]
data = open(f"{d}/map.ply", "rb").read()
end = data.index(b"end_header\n") + len(b"end_header\n")
header = data[:end].decode()
n = int(header.split("element vertex ")[1].split()[0])
props = [l.split() for l in header.splitlines() if l.startswith("property")]
assert [p[-1] for p in props[:3]] == ["x", "y", "z"], props
fmt = "<" + "".join({"float": "f", "double": "d", "uchar": "B", "int": "i", "uint": "I"}[p[1]]
                    for p in props)
size = struct.calcsize(fmt)
rows = [struct.unpack_from(fmt, data, end + i * size)[:3] for i in range(n)]
lines = [f"{x:.4f} {y:.4f} {z:.4f}" for x, y, z in rows]
lines[987] = lines[987].rsplit(" ", 1)[0] + " abc"
with open(f"{d}/map.pcd", "w") as f:
    f.write(f"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\n"
            f"HEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n" + "\n".join(lines) + "\n")
os.remove(f"{d}/map.ply")
PY
expect_failure word_in_pcd "map.pcd" "line 998" "point 987" "field 'z'" "'abc'"

# limner eval: a colored map or a report made from another bundle.
"$L" synth --out "$OUT/other" --seed 6 --points 20000 --images 3 --width 320 --height 256 --quiet
"$L" colorize "$OUT/base" --out "$OUT/base.ply" --report "$OUT/base.json" --no-refine --quiet
"$L" colorize "$OUT/other" --out "$OUT/other.ply" --report "$OUT/other.json" --no-refine --quiet
"$L" eval "$OUT/base" "$OUT/base.ply" --report "$OUT/base.json" >/dev/null ||
  fail "eval refused a bundle's own colored map"
if "$L" eval "$OUT/other" "$OUT/base.ply" 2>"$OUT/eval_map.err" >/dev/null; then
  fail "eval accepted another bundle's colored map"
fi
grep -q "not made from this bundle" "$OUT/eval_map.err" || fail "eval: $(cat "$OUT/eval_map.err")"
if "$L" eval "$OUT/base" "$OUT/base.ply" --report "$OUT/other.json" 2>"$OUT/eval_report.err" \
    >/dev/null; then
  fail "eval accepted a report naming images the bundle lacks"
fi
grep -q "img_0002.png' is not in the bundle" "$OUT/eval_report.err" ||
  fail "eval: $(cat "$OUT/eval_report.err")"
echo "ok: eval refuses another bundle's colored map and report"

# Usage errors exit 2, bad input 1.
rc=0
"$L" colorize 2>/dev/null || rc=$?
check "a usage error exits 2 (got $rc)" "$rc == 2"

echo "ok: every bad input rejected with a clear error"
