#!/usr/bin/env bash
# Installs missing dependencies, then configures and builds everything (Release, Ninja).
# BUILD_DIR (default: build; a relative path is relative to the repository root) selects the
# build tree.
set -euo pipefail
cd "$(dirname "$0")/.."

bash scripts/setup.sh

build_dir="${BUILD_DIR:-build}"
# Configure's status chatter (it names local paths) is dropped; warnings and errors go to stderr.
cmake -S . -B "$build_dir" -G Ninja -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build "$build_dir" -j"$(nproc)"
