#!/usr/bin/env bash
# Installs the Debian 12 packages Limner builds and tests with, if missing.
# Sourced by tests/run.sh and deploy/quickstart.sh.
LIMNER_APT_PACKAGES=(
  build-essential cmake pkg-config ccache git python3
  libeigen3-dev libopencv-dev libpcl-dev libceres-dev libopenvdb-dev libtbb-dev
  libcpp-httplib-dev libsqlite3-dev libyaml-cpp-dev nlohmann-json3-dev libcli11-dev
  libgtest-dev libgmock-dev libbenchmark-dev
  nodejs chromium
)
# The web viewer builds with npm (web/), the browser test drives Debian's
# Chromium. A nodejs that bundles npm (e.g. NodeSource's) needs no Debian
# npm package, which would conflict with it.
command -v npm >/dev/null 2>&1 || LIMNER_APT_PACKAGES+=(npm)

limner_install_deps() {
  local missing=()
  for p in "${LIMNER_APT_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  if [ ${#missing[@]} -eq 0 ]; then return 0; fi
  echo "installing: ${missing[*]}"
  local SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
}

limner_build() {
  local build_dir="$1"
  cmake -S "$LIMNER_ROOT" -B "$build_dir" -DCMAKE_BUILD_TYPE=Release >"$build_dir.configure.log" 2>&1 ||
    { cat "$build_dir.configure.log"; return 1; }
  cmake --build "$build_dir" -j"$(nproc)"
}

# npm ci + build of the viewer (web/dist, served by limnerd at /), and the
# browser test's playwright-core (tests/browser). Only the npm registry is
# used; versions are pinned by the committed package-lock.json files.
limner_build_web() {
  (cd "$LIMNER_ROOT/web" && npm ci --no-audit --no-fund --loglevel=error && npm run build --silent)
}
limner_install_browser_test_deps() {
  (cd "$LIMNER_ROOT/tests/browser" && npm ci --no-audit --no-fund --loglevel=error)
}
