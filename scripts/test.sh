#!/usr/bin/env bash
# Builds, then runs the tests registered with CTest and exits with CTest's status.
#
#   bash scripts/test.sh                    every test, Release build in build/ (BUILD_DIR)
#   SANITIZE=address bash scripts/test.sh   AddressSanitizer + UndefinedBehaviorSanitizer (clang)
#                                           in build-asan/: the sanitized tests below, and a short
#                                           run of every fuzz target (label fuzz)
#   SANITIZE=thread bash scripts/test.sh    ThreadSanitizer (clang) in build-tsan/: the sanitized
#                                           tests below
#   CI=true bash scripts/test.sh            (.ci/run) the full run, then SANITIZE=address
#
# Each kind of build is configured by scripts/build.sh from its preset of CMakePresets.json
# (release, asan, tsan), so CI builds exactly what `cmake --preset <name>` does.
#
# A sanitizer build registers only the tests it runs (tests/CMakeLists.txt): the labels rt,
# control, db, hardware, server (the control loop's tests are among them), faults and
# include_rules; closed_loop, bench and browser are left out (README, "Sanitizers and fuzzing",
# says why). Every finding is fatal
# (tests/sanitizers/options.cpp), so it fails its test.
#
# The last line printed is CTest's summary ("100% tests passed, 0 tests failed out of N", or
# the failure summary): CTest prints the total time and the list of failed tests after it, so
# that line is held back and printed last. With CI=true there are two runs: each prints its own
# summary as it ends, and the last line is then one summary line in CTest's own form over both
# runs together (tests and failures added up), so it says "0 tests failed" only if neither run
# failed; the exit status is non-zero if either run failed.
set -euo pipefail
cd "$(dirname "$0")/.."

ctest_prefix=()
# Tests whose point is a wall-clock bound that a sanitizer's slowdown, not a bug, can miss; the
# sanitizer runs leave them to the full run (README, "Sanitizers and fuzzing").
sanitizer_timing_tests='^TrialWriterTest\.CommitsWithin100msWithoutFlush$'

summary_pattern='^[0-9]+% tests passed, [0-9]+ tests? failed out of [0-9]+'

# run_ctest BUILD_DIR [CTEST ARGS...]: runs CTest, prints its summary line last, and leaves the
# line in last_summary and CTest's status in last_status.
run_ctest() {
  local build_dir="$1"
  shift
  local summary_file
  summary_file="$(mktemp)"
  set +e
  "${ctest_prefix[@]}" ctest --test-dir "$build_dir" --output-on-failure -j2 --timeout 900 "$@" 2>&1 |
    awk -v pattern="$summary_pattern" -v out="$summary_file" '
         $0 ~ pattern { summary = $0; next }
         { print; fflush() }
         END { if (summary != "") { print summary; print summary > out } }'
  last_status=${PIPESTATUS[0]}
  set -e
  last_summary="$(cat "$summary_file")"
  rm -f "$summary_file"
}

# One kind of build and its tests: SANITIZE as for scripts/build.sh.
run_suite() {
  local sanitize="$1"
  SANITIZE="$sanitize" bash scripts/build.sh
  case "$sanitize" in
    "") run_ctest "${BUILD_DIR:-build}" ;;
    address) run_ctest "${BUILD_DIR:-build-asan}" -E "$sanitizer_timing_tests" ;;
    thread)
      # clang 14's TSan cannot map its shadow memory beside the 32 bits of address randomisation
      # newer kernels default to ("unexpected memory mapping"); without randomisation it can.
      if (($(cat /proc/sys/vm/mmap_rnd_bits 2>/dev/null || echo 0) > 28)); then
        ctest_prefix=(setarch "$(uname -m)" -R)
      fi
      run_ctest "${BUILD_DIR:-build-tsan}" -E "$sanitizer_timing_tests"
      ;;
  esac
}

if [[ "${CI:-}" != "true" ]]; then
  run_suite "${SANITIZE:-}"
  exit "$last_status"
fi

# CI: the full suite, then the ASan + UBSan build of the sanitized tests and the fuzz runs. A
# failure of the first run does not skip the second (both are reported) but fails the script.
unset BUILD_DIR  # each run in its own default folder (build/, build-asan/)
run_suite ""
first_status=$last_status
first_summary=$last_summary
run_suite address
second_status=$last_status
second_summary=$last_summary

# "P% tests passed, F tests failed out of T" over both runs, rounded as CTest rounds it (never
# 100% with a failure). A run that printed no summary (it did not get to run its tests) counts
# as a failure.
read -r failed total < <(printf '%s\n%s\n' "$first_summary" "$second_summary" |
  awk '{ if (match($0, /[0-9]+ tests? failed out of [0-9]+/)) { split(substr($0, RSTART, RLENGTH), w, " ");
                                                               f += w[1]; t += w[6] } }
       END { print f + 0, t + 0 }')
if [[ -z "$first_summary" || -z "$second_summary" ]] && ((failed == 0)); then
  failed=1
  total=$((total + 1))
fi
percent=$(awk -v f="$failed" -v t="$total" 'BEGIN { p = t ? (t - f) * 100 / t : 0; if (f > 0 && p > 99) p = 99; printf "%d", p + 0.5 }')
echo
echo "test: both runs: build/ ${first_summary:-(no summary)}; build-asan/ ${second_summary:-(no summary)}"
echo "${percent}% tests passed, ${failed} tests failed out of ${total}"
if ((first_status != 0)); then exit "$first_status"; fi
exit "$second_status"
