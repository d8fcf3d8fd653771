#!/usr/bin/env bash
# api/openapi.yaml must describe exactly the routes limnerd registers: the
# router derives each route's pattern from its OpenAPI template and prints
# the table (--print-routes); a route missing on either side fails here.
# Then every documented route is checked to be served (no "no route" 404).
source "$(dirname "$0")/daemon_lib.sh"
OUT="$LIMNER_TEST_OUT/daemon_openapi"
rm -rf "$OUT" && mkdir -p "$OUT"
"$LIMNERD" --print-routes | sort >"$OUT/code.txt"
python3 - "$LIMNER_ROOT/api/openapi.yaml" <<'PY' | sort >"$OUT/spec.txt"
import re, sys
# Indentation-based, so no YAML module is needed: paths at 2, methods at 4.
in_paths, path = False, None
for line in open(sys.argv[1]):
    if re.match(r'^\S', line):
        in_paths = line.startswith('paths:')
        continue
    if not in_paths:
        continue
    m = re.match(r"^  (/\S*):\s*$", line)
    if m:
        path = m.group(1)
        continue
    m = re.match(r'^    (get|put|post|delete|patch|options|head):', line)
    if m and path:
        print(m.group(1).upper(), path)
PY
[ -s "$OUT/spec.txt" ] || fail "no paths parsed from api/openapi.yaml"
if ! diff -u "$OUT/spec.txt" "$OUT/code.txt" >"$OUT/diff.txt"; then
  cat "$OUT/diff.txt"
  fail "api/openapi.yaml (-) and the daemon's routes (+) differ"
fi
echo "ok: api/openapi.yaml lists exactly the $(wc -l <"$OUT/code.txt") routes limnerd registers"

PORT=$(free_port)
start_daemon "$OUT/data" "$PORT" "$OUT/limnerd.log"
while read -r method path; do
  url="http://127.0.0.1:$PORT$(echo "$path" | sed 's/{sid}/0000000000000000/; s/{name}/cam/; s/{filename}/a.png/; s/{source_index}/0/')"
  curl -s -o "$OUT/resp" -X "$method" "$url" || fail "$method $url: no answer"
  if grep -qE '"no route|method_not_allowed' "$OUT/resp"; then
    fail "$method $path is documented but not served: $(cat "$OUT/resp")"
  fi
done <"$OUT/spec.txt"
echo "ok: every documented route is served"
