#!/usr/bin/env bash
# Builds everything, then runs every test registered with CTest and exits with CTest's status.
# The last line printed is CTest's summary ("100% tests passed, 0 tests failed out of N", or
# the failure summary): CTest itself prints the total time and the list of failed tests after
# it, so that line is held back and printed last; nothing else is added or dropped.
set -euo pipefail
cd "$(dirname "$0")/.."

bash scripts/build.sh

build_dir="${BUILD_DIR:-build}"
set +e
ctest --test-dir "$build_dir" --output-on-failure -j2 --timeout 900 2>&1 |
  awk '/^[0-9]+% tests passed, [0-9]+ tests? failed out of [0-9]+/ { summary = $0; next }
       { print; fflush() }
       END { if (summary != "") print summary }'
status=${PIPESTATUS[0]}
exit "$status"
