#!/usr/bin/env bash
# Installs what is missing, builds, and runs every test: unit tests (ctest),
# end-to-end runs of the CLI on synthetic and real data, bad-input checks.
set -euo pipefail
LIMNER_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export LIMNER_ROOT
source "$LIMNER_ROOT/tests/deps.sh"
limner_install_deps

BUILD="${LIMNER_BUILD_DIR:-$LIMNER_ROOT/build}"
mkdir -p "$BUILD"
limner_build "$BUILD"
echo "== web viewer (npm ci, build)"
limner_build_web
limner_install_browser_test_deps
export LIMNER_BIN="$BUILD/bin"
export LIMNER_TEST_OUT="${LIMNER_TEST_OUT:-$LIMNER_ROOT/tests/out}"
mkdir -p "$LIMNER_TEST_OUT"

echo "== unit tests"
(cd "$BUILD" && ctest --output-on-failure -j2)

for t in "$LIMNER_ROOT"/tests/e2e/*.sh; do
  case "$t" in *lib.sh) continue ;; esac  # helpers sourced by the scripts
  echo "== $(basename "$t")"
  bash "$t"
done
echo "== all tests passed"
