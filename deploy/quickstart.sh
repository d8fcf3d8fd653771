#!/usr/bin/env bash
# Quickstart on a fresh Debian 12 machine: installs what is missing, builds,
# makes the demo session (a synthetic servo-rig bundle), starts limnerd on
# 127.0.0.1:8080 with its data under ./data, uploads and processes the demo
# through the REST API and prints the viewer URL. limnerd keeps running.
set -euo pipefail
LIMNER_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export LIMNER_ROOT
source "$LIMNER_ROOT/tests/deps.sh"
limner_install_deps
BUILD="${LIMNER_BUILD_DIR:-$LIMNER_ROOT/build}"
mkdir -p "$BUILD"
limner_build "$BUILD"
limner_build_web  # web/dist: the viewer limnerd serves at /
L="$BUILD/bin/limner"
LIMNERD="$BUILD/bin/limnerd"

DATA="${LIMNER_DATA:-$PWD/data}"
LISTEN="${LIMNER_LISTEN:-127.0.0.1:8080}"
URL="http://$LISTEN"
DEMO="$DATA/demo-bundle"
mkdir -p "$DATA"
if [ ! -f "$DEMO/ground_truth/colors.ply" ]; then
  # shellcheck disable=SC2086  # LIMNER_DEMO_ARGS holds several options
  "$L" synth --out "$DEMO" --seed 1 ${LIMNER_DEMO_ARGS:-}
fi

if curl -sf "$URL/healthz" >/dev/null 2>&1; then
  echo "limnerd already answers on $URL"
else
  nohup "$LIMNERD" --data "$DATA" --listen "$LISTEN" --threads "$(nproc)" \
    >>"$DATA/limnerd.log" 2>&1 &
  echo $! >"$DATA/limnerd.pid"
  for _ in $(seq 1 100); do
    curl -sf "$URL/healthz" >/dev/null 2>&1 && break
    kill -0 "$(cat "$DATA/limnerd.pid")" 2>/dev/null || { tail "$DATA/limnerd.log"; exit 1; }
    sleep 0.1
  done
  echo "limnerd started on $URL (pid $(cat "$DATA/limnerd.pid"), log $DATA/limnerd.log)"
fi

SID=$("$L" upload "$DEMO" --server "$URL" --process --name demo | tail -1)
"$L" wait "$SID" --server "$URL"
"$L" export "$SID" --out "$DATA/demo-colored.ply" --server "$URL"
curl -sf "$URL/api/v1/sessions/$SID/images" >"$DATA/demo-report.json"
"$L" eval "$DEMO" "$DATA/demo-colored.ply" --report "$DATA/demo-report.json" >"$DATA/demo-eval.json"
echo "colored map: $DATA/demo-colored.ply"
echo "report:      $DATA/demo-report.json"
echo "metrics:     $DATA/demo-eval.json"
echo "viewer:      $URL/?session=$SID"
echo "stop limnerd: kill \$(cat $DATA/limnerd.pid)"
