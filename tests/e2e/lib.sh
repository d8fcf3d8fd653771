# Helpers for the end-to-end scripts: fail loudly, read JSON fields.
set -euo pipefail
fail() { echo "FAIL: $*" >&2; exit 1; }
# json FILE EXPR: evaluates a Python expression on the parsed document `j`.
json() { python3 -c "import json,sys; j=json.load(open(sys.argv[1])); print($2)" "$1"; }
# check "description" PYTHON-BOOLEAN-EXPR
check() {
  if python3 -c "import sys; sys.exit(0 if ($2) else 1)"; then echo "ok: $1"; else fail "$1 ($2)"; fi
}
# A bundle that shares everything with SRC but uses the reference poses.
with_reference_poses() {
  local src="$1" dst="$2"
  rm -rf "$dst" && mkdir -p "$dst"
  for f in "$src"/*; do
    [ "$(basename "$f")" = image_poses.txt ] || ln -s "$(cd "$(dirname "$f")" && pwd)/$(basename "$f")" "$dst/"
  done
  cp "$src/ground_truth/reference_poses.txt" "$dst/image_poses.txt"
}
