// `softarm sweep` and `softarm sweep-merge` (README "Sweeps"): the run list of a sweep (targets
// from a CSV or a joint-variable grid, times estimators, times gain sets), its CSV, heatmaps and
// summary, shards and their merge, and a Slurm script. The runs themselves are the sweep
// engine's (server/sweep.hpp).
#pragma once

#include <cstddef>
#include <string>
#include <vector>

#include "server/cli.hpp"
#include "server/json_out.hpp"
#include "server/sweep.hpp"

namespace softarm::server {

// The whole sweep, before sharding: runs[i].index == i, target-major, then estimator, then gains.
struct SweepPlan {
  SweepSettings settings;
  std::vector<SweepRun> runs;
  std::vector<control::Vec3> targets;      // by target_index
  std::vector<std::vector<double>> cells;  // by target_index: the grid values (axes' order)
  std::vector<GridAxis> grid;              // empty for --targets
  std::vector<control::Gains> gains;       // by gains index (the preset's if none given)
};

// Throws CliError for what only the preset can tell (e.g. a targets file that cannot be read).
SweepPlan make_sweep_plan(const SweepOptions& options);

// The runs of shard `index` of `count`: run.index % count == index.
std::vector<SweepRun> shard_runs(const std::vector<SweepRun>& runs, int index, int count);

// The CSV: header, then one line per row (each ending in '\n'). Numbers in the shortest form that
// reads back as the same double; an empty field where a value does not apply (NaN).
std::string sweep_csv_header(const SweepPlan& plan);
std::string sweep_csv_row(const SweepPlan& plan, const SweepRun& run, const SweepResult& result);

// Per (estimator, gains set): runs, reached, settle median / p90 over the reached runs, overshoot
// and final error medians over the runs that have them, failures by reason.
Json sweep_summary(const SweepPlan& plan, const std::vector<SweepRun>& runs, const std::vector<SweepResult>& results);

// `softarm sweep`; returns the exit status.
int run_sweep_command(const SweepOptions& options);
// `softarm sweep-merge`; returns the exit status (throws CliError for files that do not fit).
int run_sweep_merge(const SweepMergeOptions& options);

}  // namespace softarm::server
