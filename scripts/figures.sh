#!/usr/bin/env bash
# Regenerates the paper's figures in docs/ from scratch: builds, runs each scenario's trials with
# `softarm simulate --db` into a temporary database (each trial named as its legend shows it),
# then draws them overlaid with `softarm figure`. Nothing else is read or kept.
#
#   bash scripts/figures.sh            every figure
#   bash scripts/figures.sh paper-fig3 one of them
#
# BUILD_DIR as for build.sh. SOFTARM_FIGURES_SKIP_BUILD=1 uses the binary already built there.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"

if [[ "${SOFTARM_FIGURES_SKIP_BUILD:-0}" != 1 ]]; then
  bash "$root/scripts/build.sh" >&2
fi
build_dir="${BUILD_DIR:-build}"
[[ "$build_dir" == /* ]] || build_dir="$root/$build_dir"
softarm="$build_dir/server/softarm"
[[ -x "$softarm" ]] || { echo "figures: no softarm binary at $softarm (build first)" >&2; exit 1; }

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

# run DB NAME ARGS...: one simulate trial stored in DB under NAME; prints its trial id.
run() {
  local db="$1" name="$2"
  shift 2
  local err
  err="$("$softarm" simulate --db "$db" --name "$name" "$@" 2>&1 >/dev/null)" || {
    echo "$err" >&2
    return 1
  }
  # The one line simulate --db prints on stderr when it has stored the trial.
  grep -o 'stored as trial [0-9]*' <<<"$err" | grep -o '[0-9]*$'
}

# The paper's Fig. 3 (Sect. 4.1): paper-sim from rest, x* = 0.5, F = 0.01 along +x from 75 s.
# The integral observer as the paper writes it (anti-windup off, paper-sim's default) and with
# our anti-windup, and the RBFNN (default set, paper-sim's default: anti-windup off).
paper_fig3() {
  local db="$work/paper-fig3.db" ids=()
  local scenario=(--preset paper-sim --target 0.5 --duration 150 --force 75,0.01,0,0)
  ids+=("$(run "$db" "integral (12)" "${scenario[@]}" --estimator integral --anti-windup off)")
  ids+=("$(run "$db" "integral + anti-windup" "${scenario[@]}" --estimator integral --anti-windup on)")
  ids+=("$(run "$db" "RBFNN" "${scenario[@]}" --estimator rbfnn --rbfnn default --anti-windup off)")
  local list
  list="$(IFS=,; echo "${ids[*]}")"
  "$softarm" figure --db "$db" --trials "$list" --out "$root/docs/paper-fig3.png" \
    --signals tip,theta,u --width 1200 --height 1000 \
    --title "paper-fig3: paper-sim, x* = 0.5, F = 0.01 N on the tip from t = 75 s"
}

# The paper's experiments (Sect. 4.2, Fig. 4 and 5) as the plans in docs/plans/: one plan, the
# estimators overlaid (--estimator replaces the plan's estimator at 0 s): the integral observer
# and the RBFNN with our default set and with the paper's.
paper_plan() {
  local name="$1" title="$2" signals="$3" height="$4"
  local db="$work/$name.db" ids=() plan="$root/docs/plans/$name.json"
  ids+=("$(run "$db" "integral (12)" --plan "$plan" --estimator integral)")
  ids+=("$(run "$db" "RBFNN (default)" --plan "$plan" --estimator rbfnn --rbfnn default)")
  ids+=("$(run "$db" "RBFNN (paper)" --plan "$plan" --estimator rbfnn --rbfnn paper)")
  local list
  list="$(IFS=,; echo "${ids[*]}")"
  "$softarm" figure --db "$db" --trials "$list" --out "$root/docs/$name.png" \
    --signals "$signals" --width 1200 --height "$height" --title "$title"
}

paper_fig4a() {
  paper_plan paper-fig4a "paper-fig4a: fma-1 from rest to (x*, z*) = (9, 4) mm" tip,u 800
}

paper_fig4b() {
  paper_plan paper-fig4b "paper-fig4b: fma-1, x* = 9 mm + 3 mm sin(2 pi t / 10 s) from 5 s, z* = 4 mm" tip,u 800
}

paper_fig5() {
  paper_plan paper-fig5 "paper-fig5: fma-2 from rest to (x*, y*, z*) = (25, 26, 10) mm" tip,u 1000
}

all_figures=(paper-fig3 paper-fig4a paper-fig4b paper-fig5)
figures=("${all_figures[@]}")
if (($# > 0)); then figures=("$@"); fi
for figure in "${figures[@]}"; do
  case "$figure" in
    paper-fig3) paper_fig3 ;;
    paper-fig4a) paper_fig4a ;;
    paper-fig4b) paper_fig4b ;;
    paper-fig5) paper_fig5 ;;
    *) echo "figures: unknown figure '$figure'; figures: ${all_figures[*]}" >&2; exit 2 ;;
  esac
  echo "figures: docs/$figure.png" >&2
done
