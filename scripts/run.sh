#!/usr/bin/env bash
# Builds, then runs the softarm binary with the given arguments, from the caller's working
# directory (so relative paths such as --out run.csv land where the caller is). Build output goes
# to stderr so that stdout is the program's own (e.g. the JSON metrics line of `simulate`).
# BUILD_DIR as for build.sh (relative paths are relative to the repository root).
#
# Without arguments it starts the server on the simulated plant (preset fma-2) at
# http://127.0.0.1:8080 and prints the dashboard URL with its access token.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"

bash "$root/scripts/build.sh" >&2

build_dir="${BUILD_DIR:-build}"
[[ "$build_dir" == /* ]] || build_dir="$root/$build_dir"
if (($# == 0)); then
  set -- serve
fi
exec "$build_dir/server/softarm" "$@"
