#!/usr/bin/env bash
# Installs missing dependencies, then configures and builds everything (Ninja); arguments go to
# `cmake --build` (e.g. `--target fuzz_requests` builds just that).
# BUILD_DIR (a relative path is relative to the repository root) selects the build tree.
# SANITIZE selects the kind of build:
#   (unset)   Release with GCC, into build/;
#   address   clang, AddressSanitizer + UndefinedBehaviorSanitizer and the libFuzzer targets of
#             tests/fuzz, into build-asan/;
#   thread    clang, ThreadSanitizer, into build-tsan/.
set -euo pipefail
cd "$(dirname "$0")/.."

bash scripts/setup.sh

sanitize="${SANITIZE:-}"
case "$sanitize" in
  "")
    build_dir="${BUILD_DIR:-build}"
    options=(-DCMAKE_BUILD_TYPE=Release)
    ;;
  address)
    build_dir="${BUILD_DIR:-build-asan}"
    options=(-DCMAKE_BUILD_TYPE=Debug -DCMAKE_CXX_COMPILER=clang++ -DSOFTARM_SANITIZE=address -DSOFTARM_FUZZ=ON)
    ;;
  thread)
    build_dir="${BUILD_DIR:-build-tsan}"
    options=(-DCMAKE_BUILD_TYPE=Debug -DCMAKE_CXX_COMPILER=clang++ -DSOFTARM_SANITIZE=thread)
    ;;
  *)
    echo "build: SANITIZE must be address or thread (or unset), not '$sanitize'" >&2
    exit 2
    ;;
esac
# Configure's status chatter (it names local paths) is dropped; warnings and errors go to stderr.
cmake -S . -B "$build_dir" -G Ninja "${options[@]}" >/dev/null
cmake --build "$build_dir" -j"$(nproc)" "$@"
