#!/usr/bin/env bash
# Builds, then runs every benchmark in tests/bench for real (CTest only smoke-runs them).
# Extra arguments are passed to every benchmark, e.g. --benchmark_filter=Csv.
set -euo pipefail
cd "$(dirname "$0")/.."

bash scripts/build.sh >&2

build_dir="${BUILD_DIR:-build}"
shopt -s nullglob
benches=("$build_dir"/tests/bench/*_bench)
if ((${#benches[@]} == 0)); then
  echo "bench: no benchmarks built (tests/bench/*_bench.cpp)" >&2
  exit 1
fi
for bench in "${benches[@]}"; do
  [[ -x "$bench" ]] || continue
  echo "== $(basename "$bench")"
  "$bench" --benchmark_min_time=1 "$@"
done
