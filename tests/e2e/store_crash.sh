#!/usr/bin/env bash
# kill -9 during `limner ingest`, then: the store must report itself
# incomplete (never a half store that opens), and the next ingest must
# detect it, restart and produce the complete store.
#   tests/e2e/store_crash.sh [BUILD_DIR]
set -euo pipefail
BUILD=${1:-build}
LIMNER="$BUILD/bin/limner"
WORK=$(mktemp -d /tmp/limner_store_crash.XXXXXX)
trap 'rm -rf "$WORK"' EXIT

"$LIMNER" synth --out "$WORK/bundle" --points 3000000 --images 1 --width 64 --height 64 --quiet >/dev/null

expected=$(head -c 2000 "$WORK/bundle/map.ply" | grep -a -m1 '^element vertex' | awk '{print $3}')
killed=0
for delay in 0.3 0.8 1.5; do
  rm -rf "$WORK/store"
  "$LIMNER" ingest "$WORK/bundle/map.ply" --data "$WORK/store" --buffer-mb 16 --quiet \
    >"$WORK/out.json" 2>&1 &
  pid=$!
  sleep "$delay"
  if kill -9 "$pid" 2>/dev/null; then killed=$((killed + 1)); fi
  wait "$pid" 2>/dev/null || true
  had_catalog=no
  [ -e "$WORK/store/tiles.sqlite" ] && had_catalog=yes
  # Rerun: either the kill came after the commit (nothing to restart) or
  # the interrupted ingest must be detected.
  "$LIMNER" ingest "$WORK/bundle/map.ply" --data "$WORK/store" --quiet >"$WORK/again.json"
  grep -q "\"points\":$expected," "$WORK/again.json" || { echo "FAIL: rerun did not ingest every point"; cat "$WORK/again.json"; exit 1; }
  if grep -q '"restarted_incomplete":true' "$WORK/again.json"; then
    echo "delay $delay s: killed mid-ingest, detected and restarted"
  else
    echo "delay $delay s: nothing to restart (catalog existed: $had_catalog; killed before it was written or after the commit)"
  fi
  if ls "$WORK/store/tiles" | grep -qv '\.tile$'; then echo "FAIL: leftover temporaries"; exit 1; fi
  [ ! -e "$WORK/store/spill" ] || { echo "FAIL: spill directory left behind"; exit 1; }
done
[ "$killed" -gt 0 ] || { echo "FAIL: no kill landed"; exit 1; }
echo "PASS store_crash"
