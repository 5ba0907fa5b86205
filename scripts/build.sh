#!/usr/bin/env bash
# Installs missing dependencies, then configures and builds everything (Ninja); arguments go to
# `cmake --build` (e.g. `--target fuzz_requests` builds just that).
# BUILD_DIR (a relative path is relative to the repository root) selects the build tree.
# SANITIZE selects the kind of build, a configure preset of CMakePresets.json:
#   (unset)   preset release: Release with GCC, into build/;
#   address   preset asan: clang, AddressSanitizer + UndefinedBehaviorSanitizer and the libFuzzer
#             targets of tests/fuzz, into build-asan/;
#   thread    preset tsan: clang, ThreadSanitizer, into build-tsan/.
# (`cmake --preset debug` gives a GCC Debug build in build-debug/; not used by the scripts.)
set -euo pipefail
cd "$(dirname "$0")/.."

bash scripts/setup.sh

sanitize="${SANITIZE:-}"
# The preset and its binaryDir (CMakePresets.json).
case "$sanitize" in
  "") preset=release folder=build ;;
  address) preset=asan folder=build-asan ;;
  thread) preset=tsan folder=build-tsan ;;
  *)
    echo "build: SANITIZE must be address or thread (or unset), not '$sanitize'" >&2
    exit 2
    ;;
esac
# BUILD_DIR, if set, replaces the preset's folder.
build_dir="${BUILD_DIR:-$folder}"
# Configure's status chatter (it names local paths) is dropped; warnings and errors go to stderr.
cmake --preset "$preset" -B "$build_dir" >/dev/null
cmake --build "$build_dir" -j"$(nproc)" "$@"
