#!/usr/bin/env bash
# Reproduces the alignment figures of the issue "Target-free 3D-2D
# estimation" (targets 1-4) from a build directory (default build-align).
# Usage: tests/bench/align_figures.sh [BUILD_DIR]
set -euo pipefail
build=${1:-build-align}
root=$(cd "$(dirname "$0")/../.." && pwd)
bin="$build/bin"
synth=${SYNTH_DIR:-/tmp/limner_synth_default}
[ -d "$synth" ] || "$bin/limner" synth --out "$synth" --quiet
echo "== 1. default synthetic bundle (coarse errors <= 3 deg / 15 cm)"
"$bin/align_benchmark" --bundle "$synth" | tail -1
echo "== 2. starts of 5 deg / 30 cm from the reference"
"$bin/align_benchmark" --bundle "$synth" --perturb 5 0.3 | tail -1
echo "== 3. OpenCalib scenes, reference rotated roll/pitch/yaw 3/3/3 deg"
for s in manual0 ours1 ours2 ours3; do
  echo "-- $s"
  "$bin/align_benchmark" --bundle "$root/tests/data/opencalib/$s" --rpy 3 3 3 | head -1 | cut -c1-200
done
echo "== 4. one 1280x1024 image, 500 k-point scene, one core"
"$bin/align_benchmark" --benchmark_filter=BM_AlignImage
