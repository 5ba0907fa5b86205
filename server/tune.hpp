// Certified auto-tune (README "Tune"): a search over kp, km, kv, alpha and kI that evaluates only
// gains inside the region where the gating conditions (23a) and (23b) hold
// (control::stability_report, report.ok), scored by closed-loop runs of a scenario on the sweep
// engine. `softarm tune` and POST /api/tune (a background job of the server) both run it.
//
// Search: in log space around the preset's gains, each gain within [g / range, g * range]. Round
// 0 evaluates the preset's gains and a Latin-hypercube sample of the box, every point of which is
// drawn again until its stability report is ok; then rounds of coordinate search from the best
// point (each gain times and divided by a step factor; the factor shrinks when a round finds
// nothing better). A point outside the box or failing the report is rejected, never moved (clipped)
// into it. Deterministic for a given seed, whatever the number of worker threads.
#pragma once

#include <atomic>
#include <cstddef>
#include <functional>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "control/params.hpp"
#include "control/stability.hpp"
#include "control/types.hpp"
#include "server/cli.hpp"
#include "server/json_out.hpp"
#include "server/sweep.hpp"

namespace softarm::server {

struct TuneSettings {
  SweepSettings sweep;  // preset, duration, band
  control::EstimatorKind estimator = control::EstimatorKind::kIntegral;
  std::string estimator_label = "integral";
  std::vector<control::Vec3> targets;        // the scenario without a plan: one run per target
  std::shared_ptr<const CompiledPlan> plan;  // else one run of this plan
  int budget_runs = kDefaultTuneBudgetRuns;  // closed-loop runs in all, the preset's included
  unsigned seed = 1;
  double range = 4.0;  // the search box: g / range .. g * range
  TuneWeights weights;
  int jobs = 0;  // worker threads (<= 0: all cores)
};

struct TuneProgress {
  int round = 0;   // 0: the preset and the coarse sample
  int rounds = 0;  // estimated total (the budget's)
  std::size_t runs_done = 0;
  std::size_t runs_total = 0;  // the budget, or fewer if the search ends early
  double best_cost = std::numeric_limits<double>::infinity();
  double elapsed_s = 0.0;
};

// One evaluated gains set.
struct TuneCandidate {
  control::Gains gains;
  bool certified = false;  // its stability report was ok (every evaluated one is)
  double cost = std::numeric_limits<double>::infinity();
  int round = 0;
};

struct TuneResult {
  control::Gains preset_gains;
  control::Gains best_gains;
  double preset_cost = std::numeric_limits<double>::infinity();
  double best_cost = std::numeric_limits<double>::infinity();
  control::StabilityReport preset_report;
  control::StabilityReport best_report;
  std::vector<SweepResult> before;   // per scenario run, preset gains
  std::vector<SweepResult> after;    // per scenario run, best gains
  std::vector<double> before_costs;  // the runs' costs
  std::vector<double> after_costs;
  std::vector<TuneCandidate> evaluated;  // in order of evaluation, the preset's first
  std::size_t rejected = 0;              // points the report refused (never run)
  std::size_t runs = 0;
  int rounds = 0;
  bool cancelled = false;
  double wall_s = 0.0;
};

// The preset's small default scenario: model tips across its workspace (2 or 3 targets).
std::vector<control::Vec3> default_tune_targets(const control::Preset& preset);
// Simulated seconds per run when none is given: long enough for the preset's gains to settle.
double default_tune_duration_s(const control::Preset& preset);

// The report the server and check-gains use for these gains on this preset.
control::StabilityReport tune_report(const control::Preset& preset, const control::Gains& gains);

// The search. progress after every finished run and round (serialised). A set cancel ends it
// after the runs under way; the result then holds the best so far (cancelled = true). Throws
// std::invalid_argument for an empty scenario or a budget below the scenario's size.
TuneResult run_tune(const TuneSettings& settings, const std::function<void(const TuneProgress&)>& progress = {},
                    const std::atomic<bool>* cancel = nullptr);

// {"preset","estimator","scenario","budget_runs","runs","rounds","rejected","cancelled","wall_s",
//  "weights":{..},"preset_gains":{..},"gains":{..},"preset_cost","cost",
//  "stability": the check-gains JSON of the best gains,
//  "before_after":[{"target_m","before":{"reached","settle_s","overshoot_pct","final_error_m",
//  "effort_u2_s","cost","failure"},"after":{..}}, ...]}
Json tune_result_to_json(const TuneSettings& settings, const TuneResult& result);
// The before/after table for people.
std::string tune_result_table(const TuneSettings& settings, const TuneResult& result);

// The overlay figure: the true tip against the target over time for the preset gains and the
// best gains, the scenario's runs one after the other on one time axis (runs them once more,
// with on_sample). Throws std::invalid_argument as render_comparison.
std::vector<std::uint8_t> tune_figure_png(const TuneSettings& settings, const TuneResult& result);

struct TuneOptions;
// `softarm tune`: the search with a progress bar on stderr, the result on stdout, and with --out
// DIR also DIR/tune.json and DIR/tune.png. Returns the exit code (0; 1 cancelled or failed).
int run_tune_command(const TuneOptions& options);

}  // namespace softarm::server
