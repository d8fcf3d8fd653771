#!/usr/bin/env bash
# Quickstart on a fresh Debian 12 machine: installs what is missing, builds,
# makes the demo session (a synthetic servo-rig bundle) and colors it.
# The daemon (limnerd) is not in this build yet: once it lands this script
# starts it on 127.0.0.1:8080 with data under ./data and prints the viewer URL.
set -euo pipefail
LIMNER_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export LIMNER_ROOT
source "$LIMNER_ROOT/tests/deps.sh"
limner_install_deps
mkdir -p "$LIMNER_ROOT/build"
limner_build "$LIMNER_ROOT/build"
L="$LIMNER_ROOT/build/bin/limner"

DATA="${LIMNER_DATA:-$PWD/data}"
DEMO="$DATA/demo-bundle"
mkdir -p "$DATA"
if [ ! -f "$DEMO/ground_truth/colors.ply" ]; then
  "$L" synth --out "$DEMO" --seed 1
fi
"$L" colorize "$DEMO" --out "$DATA/demo-colored.ply" --report "$DATA/demo-report.json"
"$L" eval "$DEMO" "$DATA/demo-colored.ply" --report "$DATA/demo-report.json" >"$DATA/demo-eval.json"
echo "colored map: $DATA/demo-colored.ply"
echo "report:      $DATA/demo-report.json"
echo "metrics:     $DATA/demo-eval.json"
