#!/usr/bin/env bash
# Runs one fuzz target of tests/fuzz for a long time (the suite runs each for 10 s):
#   bash scripts/fuzz.sh TARGET [SECONDS] [LIBFUZZER OPTIONS...]
# TARGET: requests, client_message, ndi_reply, modbus_response, modbus_request, igtl, lab_config.
# SECONDS defaults to 600. Builds the target first in the ASan + UBSan build (build-asan/, or
# BUILD_DIR). The corpus grows in the build folder (BUILD_DIR/tests/fuzz/corpus/TARGET), seeded
# from the committed tests/fuzz/corpus/TARGET, which stays as it is; a crash is written to
# BUILD_DIR/tests/fuzz/artifacts/ and libFuzzer's log names the file. Re-run a crash with
# `BUILD_DIR/tests/fuzz/fuzz_TARGET FILE`; once fixed, copy it into tests/fuzz/corpus/TARGET/
# (a regression seed that every suite run replays).
set -euo pipefail
cd "$(dirname "$0")/.."

targets=(requests client_message ndi_reply modbus_response modbus_request igtl lab_config)
if (($# < 1)) || [[ " ${targets[*]} " != *" $1 "* ]]; then
  echo "usage: bash scripts/fuzz.sh TARGET [SECONDS] [LIBFUZZER OPTIONS...]" >&2
  echo "targets: ${targets[*]}" >&2
  exit 2
fi
target="$1"
seconds="${2:-600}"
shift $(($# >= 2 ? 2 : 1))
if ! [[ "$seconds" =~ ^[0-9]+$ ]] || ((seconds < 1)); then
  echo "fuzz: SECONDS must be a positive whole number, not '$seconds'" >&2
  exit 2
fi

build_dir="${BUILD_DIR:-build-asan}"
SANITIZE=address BUILD_DIR="$build_dir" bash scripts/build.sh --target "fuzz_$target" >&2
corpus="$build_dir/tests/fuzz/corpus/$target"
artifacts="$build_dir/tests/fuzz/artifacts"
mkdir -p "$corpus" "$artifacts"
exec "$build_dir/tests/fuzz/fuzz_$target" -max_total_time="$seconds" -timeout=20 -print_final_stats=1 \
  -artifact_prefix="$artifacts/$target-" "$@" "$corpus" "tests/fuzz/corpus/$target"
