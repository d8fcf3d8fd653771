#!/usr/bin/env bash
# Real-data estimation benchmark (issue 17): every real bundle under ../shared/data from its given
# start, OpenCalib from 10 random 2 deg / 5 cm starts, and every bundle from seeded random starts
# of 1, 2, 3 deg x 5, 10 cm. Prints per scene the share refined, the share refined within 0.5 deg,
# the median and worst rotation error and the share made worse than its start.
#   LIMNER_BIN=build/bin tests/bench/realdata_bench.sh [--seeds N] [--jobs N] [--json FILE] ...
# About 4 min on two cores with the defaults (2 seeds). Results: docs/results/estimation.md.
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
bin="${LIMNER_BIN:-$root/build/bin}"
data="${LIMNER_DATA:-$root/../shared/data}"
[ -d "$data" ] || data=/work/shared/data
exec python3 "$root/tests/bench/realdata_bench.py" --bin "$bin/align_benchmark" --data "$data" "$@"
