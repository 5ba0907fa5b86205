#!/usr/bin/env bash
# Installs what softarm needs to build and test on Debian 12 (run as root). Idempotent: when
# every package is present it prints nothing and touches nothing (no apt-get update).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"

# One list for every build and test dependency; later issues append here.
packages=(
  cmake
  ninja-build
  g++
  pkg-config
  libeigen3-dev
  nlohmann-json3-dev
  libmujoco-dev
  libboost1.81-dev
  libopencv-core-dev
  libopencv-imgproc-dev
  libopencv-imgcodecs-dev
  libsqlite3-dev
  # MCAP export: zstd-compressed chunks, zlib's CRC-32.
  libzstd-dev
  zlib1g-dev
  sqlite3
  libgtest-dev
  libgmock-dev
  libbenchmark-dev
  libmodbus-dev
  libopenigtlink-dev
  chromium
  # The sanitizer builds and fuzz targets (SANITIZE=address|thread): clang 14 with its runtimes
  # (ASan, UBSan, TSan, libFuzzer; a Recommends of clang-14 that --no-install-recommends skips)
  # and llvm-symbolizer, which the runtimes call to put file and line into their reports.
  clang
  libclang-rt-14-dev
  llvm
  # The layout check of the suite (scripts/format.sh --check, clang-format 14) and
  # scripts/tidy.sh (clang-tidy 14, run by hand).
  clang-format
  clang-tidy
)
# Node.js runs npm for the dashboard's packages and the browser tests. A node already on the
# machine (whatever its source) is used as it is; Debian's only where there is none.
if ! command -v node >/dev/null 2>&1; then
  packages+=(nodejs npm)
fi

missing=()
for pkg in "${packages[@]}"; do
  # dpkg -s succeeds for packages that were removed but not purged; check the status word too.
  if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q 'install ok installed'; then
    missing+=("$pkg")
  fi
done

if ((${#missing[@]} > 0)); then
  if ((EUID != 0)); then
    echo "setup: missing packages, and installing them needs root; run as root:" >&2
    echo "  apt-get update && apt-get install -y --no-install-recommends ${missing[*]}" >&2
    exit 1
  fi
  echo "setup: installing ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  echo "setup: done"
fi

# npm packages, exactly as the committed lock files say: uPlot for the dashboard (served from
# web/node_modules), playwright-core for the browser tests (it drives the chromium above and
# never downloads a browser). Reinstalled only when node_modules is missing or older than its
# lock file; npm keeps node_modules/.package-lock.json as the record of the last install.
for dir in web tests/browser; do
  lock="$root/$dir/package-lock.json"
  record="$root/$dir/node_modules/.package-lock.json"
  if [[ ! -f "$record" || "$lock" -nt "$record" ]]; then
    echo "setup: npm ci in $dir"
    (cd "$root/$dir" && PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 npm ci --no-audit --no-fund --loglevel=error >/dev/null)
  fi
done
