// The sweep engine: many closed-loop runs on the simulated plant, in-process, spread over worker
// threads (each run builds its own plant and controller, nothing is shared between runs). It
// scores each run as a lab would: the true tip (the plant's, noise-free) against the target over
// the preset's regulated coordinates. `softarm sweep` and `softarm tune` drive it.
#pragma once

#include <atomic>
#include <chrono>
#include <cstddef>
#include <functional>
#include <limits>
#include <memory>
#include <optional>
#include <ostream>
#include <string>
#include <vector>

#include "control/params.hpp"
#include "control/types.hpp"
#include "server/simulation.hpp"

namespace softarm::server {

struct CompiledPlan;

// What every run of a sweep shares.
struct SweepSettings {
  control::Preset preset;                       // with its tracker noise, latency and regulators
  double duration_s = 12.0;                     // per run
  std::optional<ForceEvent> force;              // the same disturbance in every run
  double band_m = 1e-3;                         // "reached": within this of the target, for good
  double final_window_s = 1.0;                  // final_error_m is the mean error over the last window
  std::optional<control::MappingKind> mapping;  // default: the preset's
};

// One run: a target, an estimator and a gains set. Rows keep the order of the runs they came from.
struct SweepRun {
  std::size_t index = 0;  // the run's place in the whole sweep (all shards)
  int target_index = 0;   // the target's row in the target list
  control::Vec3 target_m = control::Vec3::Zero();
  std::string estimator_label = "integral";  // as written in the CSV ("rbfnn:paper", ...)
  control::EstimatorKind estimator = control::EstimatorKind::kIntegral;
  std::optional<control::RbfnnParams> rbfnn;  // default: the preset's default set
  int gains_index = -1;                       // -1: the preset's gains
  std::optional<control::Gains> gains;
  // A trial plan to run instead of target_m (compile_plan's schedule and paths, shared by every
  // run of it; its duration replaces SweepSettings::duration_s). Scored against the target in
  // force at each tick: a target change of 1 mm or more starts a new step (overshoot: the
  // largest over the steps; settle_s: from the last step's start).
  std::shared_ptr<const CompiledPlan> plan;
  // Called with every sample on the worker thread that runs it (e.g. to draw the run).
  std::function<void(const control::Sample&)> on_sample;
};

enum class SweepFailure { kNone, kNeverWithinBand, kUnreachable, kFault };
const char* to_string(SweepFailure failure) noexcept;  // "", "never_within_1mm", "unreachable", "fault"

struct SweepResult {
  bool reached = false;                                        // within band_m at the end, and from settle_s on
  double settle_s = std::numeric_limits<double>::quiet_NaN();  // last time outside the band; NaN if not reached
  // Largest excursion of the true tip beyond the target along the step (target - start), in % of
  // the step's length; 0 if it never went beyond, NaN for a step under 1 mm.
  double overshoot_pct = std::numeric_limits<double>::quiet_NaN();
  double final_error_m = std::numeric_limits<double>::quiet_NaN();  // mean |error| over the final window
  double iae_m_s = std::numeric_limits<double>::quiet_NaN();        // integral of |error| dt
  double effort_u2_s = std::numeric_limits<double>::quiet_NaN();    // integral of sum_j u_j^2 dt
  double step_m = std::numeric_limits<double>::quiet_NaN();         // |target - start|
  SweepFailure failure = SweepFailure::kNone;
  std::string detail;   // the failure's message (unreachable, fault)
  double wall_s = 0.0;  // the run's own wall time
};

// One run, on the calling thread. Never throws: an unreachable target or a failing plant is a
// failure of the row. A set `cancel` ends it within a simulated second (failure kFault, detail
// "cancelled"), so a server's stop never waits for a whole run.
SweepResult run_sweep_case(const SweepSettings& settings, const SweepRun& run,
                           const std::atomic<bool>* cancel = nullptr);

// progress(done, total) after each finished run, from the worker that finished it (calls are
// serialised, never concurrent).
using SweepProgress = std::function<void(std::size_t done, std::size_t total)>;

// Every run on `jobs` worker threads (<= 0: all cores); results[i] belongs to runs[i]. A set
// `cancel` stops handing out runs; the rows not run are left with failure kFault and detail
// "cancelled".
std::vector<SweepResult> run_sweep(const SweepSettings& settings, const std::vector<SweepRun>& runs, int jobs,
                                   const SweepProgress& progress = {}, const std::atomic<bool>* cancel = nullptr);

// A progress bar for run_sweep's progress on stderr: runs done / total, runs per second and the
// ETA. On a terminal it redraws one line with '\r'; otherwise (a CI log, a Slurm output file) it
// writes a line each time another 5 % is done or 10 s have passed, and the last one.
class SweepProgressBar {
 public:
  // unit: what is counted ("runs"; softarm export counts "samples").
  SweepProgressBar(std::ostream& out, bool terminal, std::string label, std::string unit = "runs");
  // As SweepProgress (serialised calls).
  void update(std::size_t done, std::size_t total);

 private:
  std::ostream& out_;
  bool terminal_;
  std::string label_;
  std::string unit_;
  std::chrono::steady_clock::time_point start_;
  std::chrono::steady_clock::time_point last_line_;
  std::size_t last_step_ = 0;  // 5 % steps written (not on a terminal)
};

// Worker threads for `jobs` (<= 0: std::thread::hardware_concurrency(), at least 1).
int sweep_jobs(int jobs) noexcept;

}  // namespace softarm::server
