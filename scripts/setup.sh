#!/usr/bin/env bash
# Installs what softarm needs to build and test on Debian 12 (run as root). Idempotent: when
# every package is present it prints nothing and touches nothing (no apt-get update).
set -euo pipefail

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
  sqlite3
  libgtest-dev
  libgmock-dev
  libbenchmark-dev
  libmodbus-dev
  libopenigtlink-dev
)

missing=()
for pkg in "${packages[@]}"; do
  # dpkg -s succeeds for packages that were removed but not purged; check the status word too.
  if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q 'install ok installed'; then
    missing+=("$pkg")
  fi
done

if ((${#missing[@]} == 0)); then
  exit 0
fi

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
