#!/usr/bin/env bash
# Builds, then runs the softarm binary with the given arguments, from the caller's working
# directory (so relative paths such as --out run.csv land where the caller is). Build output goes
# to stderr so that stdout is the program's own (e.g. the JSON metrics line of `simulate`).
# BUILD_DIR as for build.sh (relative paths are relative to the repository root).
#
# Without arguments it runs the paper's scenario (paper-fig3 with the integral observer) and
# writes paper-fig3.csv. A later issue makes the default `serve` (the dashboard on
# http://127.0.0.1:8080 with the simulated plant) once the server exists.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"

bash "$root/scripts/build.sh" >&2

build_dir="${BUILD_DIR:-build}"
[[ "$build_dir" == /* ]] || build_dir="$root/$build_dir"
if (($# == 0)); then
  set -- simulate --preset paper-sim --estimator integral --target 0.5 --duration 150 \
    --force 75,0.01,0,0 --out paper-fig3.csv
fi
exec "$build_dir/server/softarm" "$@"
