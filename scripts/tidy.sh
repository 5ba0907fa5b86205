#!/usr/bin/env bash
# Runs clang-tidy-14 (.clang-tidy) over our sources with the compile database of a configured
# build (compile_commands.json; BUILD_DIR, default build/). Not part of the suite: the whole tree
# takes a long time on two cores; pass files to check only those.
#
#   bash scripts/tidy.sh                          every .cpp of control/ db/ hardware/ server/
#   bash scripts/tidy.sh db/writer.cpp rt/...     only those (headers are checked through the
#                                                 .cpp files that include them)
#
# Exits non-zero if clang-tidy reports anything.
set -euo pipefail
cd "$(dirname "$0")/.."

build_dir="${BUILD_DIR:-build}"
if [[ ! -f "$build_dir/compile_commands.json" ]]; then
  echo "tidy: no $build_dir/compile_commands.json; configure first (bash scripts/build.sh or cmake --preset release)" >&2
  exit 2
fi
if (($# > 0)); then
  files=("$@")
else
  mapfile -t files < <(git ls-files 'control/*.cpp' 'db/*.cpp' 'hardware/*.cpp' 'server/*.cpp')
fi
status=0
for file in "${files[@]}"; do
  # --quiet drops the "N warnings generated" chatter; the findings stay.
  # The database holds GCC's flags: clang does not know some of its warning options.
  output="$(clang-tidy-14 --quiet -p "$build_dir" --extra-arg=-Wno-unknown-warning-option "$file" 2>/dev/null || true)"
  if [[ -n "$output" ]]; then
    printf '%s\n' "$output"
    if grep -q 'warning:\|error:' <<<"$output"; then status=1; fi
  fi
done
exit "$status"
