// A closed-loop run on the simulated plant, as fast as the CPU allows: plant read, controller
// update, plant write (which advances the physics by one control period), one logged sample per
// tick. `softarm simulate`, the closed-loop tests and the benchmarks all drive this one loop.
// As in `softarm serve`, the plant runs behind the safety layer (hardware::SafePlant with the
// preset's limits, hardware::default_safety), and the sample is filled by the loop's code
// (control::fill_sample). A run that hits no limit is what the plant and controller alone give.
#pragma once

#include <functional>
#include <limits>
#include <memory>
#include <optional>

#include "control/metrics.hpp"
#include "control/params.hpp"
#include "control/path.hpp"
#include "control/regulator.hpp"
#include "control/types.hpp"
#include "control/workspace.hpp"
#include "hardware/plant.hpp"
#include "hardware/safety.hpp"
#include "server/control_loop.hpp"

// Owned through a pointer, so that MuJoCo's header (in sim_plant.hpp) stays with the files that
// build or drive the plant; the sweep, tune, plan and App headers include this one.
namespace softarm::hardware {
class SimPlant;
}  // namespace softarm::hardware

namespace softarm::server {

struct SimulateOptions;

struct ForceEvent {
  double t0_s = 0.0;
  control::Vec3 force_n = control::Vec3::Zero();
  double duration_s = std::numeric_limits<double>::infinity();
};

struct RunSpec {
  control::Preset preset;
  control::EstimatorKind estimator = control::EstimatorKind::kIntegral;
  std::optional<control::RbfnnParams> rbfnn;    // default: the preset's default set
  std::optional<control::MappingKind> mapping;  // default: the preset's
  std::optional<control::Vec3> target_m;        // default: the rest pose
  double duration_s = 10.0;
  std::optional<ForceEvent> force;
  // A moving target from t = 0 (checked with checked_path; replaces target_m, which the caller
  // may have used as its centre).
  std::optional<control::Path> path;
  // A trial plan's schedule (compile_plan): applied at its ticks as the server's loop does; its
  // paths (the commands point into them).
  std::vector<LoopCommand> plan;
  std::vector<std::shared_ptr<const control::Path>> plan_paths;
};

// A plan's step as a run applied it.
struct AppliedStep {
  int step = 0;
  double t_s = 0.0;
};

// Thrown for a target the preset cannot reach; names the nearest reachable point.
struct UnreachableTarget : std::runtime_error {
  UnreachableTarget(const std::string& what, const control::Vec3& nearest)
      : std::runtime_error(what), nearest_m(nearest) {}
  control::Vec3 nearest_m;
};

// Thrown for a path with a point the preset cannot reach: the first such point (time from the
// path's start, position) and the reachable point nearest to it.
struct UnreachablePath : UnreachableTarget {
  UnreachablePath(const std::string& what, double t, const control::Vec3& position, const control::Vec3& nearest)
      : UnreachableTarget(what, nearest), t_s(t), position_m(position) {}
  double t_s;
  control::Vec3 position_m;
};

// A target accepted within the tolerance: what was asked, and by how much it moved.
struct CheckedTargetNote {
  control::Vec3 requested_m = control::Vec3::Zero();
  control::Vec3 target_m = control::Vec3::Zero();
  double adjusted_m = 0.0;
};

class SimulatedRun {
 public:
  // Not real-time: builds the plant and the controller, checks the target (throws
  // std::invalid_argument for a non-finite target, UnreachableTarget outside the workspace).
  explicit SimulatedRun(const RunSpec& spec);
  SimulatedRun(const SimulatedRun&) = delete;
  SimulatedRun& operator=(const SimulatedRun&) = delete;
  ~SimulatedRun();  // in simulation.cpp, where SimPlant is complete

  bool done() const noexcept { return seq_ >= ticks_; }
  std::int64_t ticks() const noexcept { return ticks_; }
  // One control tick; writes the logged sample.
  void step(control::Sample& out) noexcept;

  // Not real-time: checks the target (throws as the constructor) and hands it to the controller.
  void set_target(const control::Vec3& target_m);
  // Not real-time: checks the path (throws as checked_path) and starts it at the next step()
  // (path time 0 there), with its tracking metrics; set_target() ends it.
  void set_path(const control::Path& path);
  // With a path, tracking too.
  control::RunMetrics metrics() const;
  // The path as run (checked_path's completion), if any.
  const std::optional<control::Path>& path() const noexcept { return own_path_; }
  // The last adjustment of a target within the tolerance (checked_target), if any.
  const std::optional<CheckedTargetNote>& adjusted() const noexcept { return adjusted_; }
  const control::Regulator& regulator() const noexcept { return *regulator_; }
  control::Regulator& regulator() noexcept { return *regulator_; }
  hardware::SimPlant& plant() noexcept { return *plant_; }
  // The safety layer the plant runs behind: its state, a latched fault, the applied pressures.
  const hardware::SafePlant& safety() const noexcept { return *safe_; }
  const control::Vec3& target() const noexcept { return target_m_; }
  double period_s() const noexcept { return period_s_; }
  const std::vector<AppliedStep>& applied_steps() const noexcept { return applied_; }

 private:
  void apply_plan(double t_s) noexcept;
  void start_path(const control::Path* path) noexcept;

  RunSpec spec_;
  std::unique_ptr<hardware::SafePlant> safe_;  // owns the plant
  hardware::SimPlant* plant_ = nullptr;
  std::unique_ptr<control::Regulator> regulator_;
  control::MetricsAccumulator metrics_;
  std::unique_ptr<control::TrackingAccumulator> tracking_;  // with a path
  std::optional<control::Path> own_path_;                   // --path's or set_path()'s checked copy
  // The path the target follows (own_path_ or a plan's, which the spec owns), its time and the
  // tracking window's clock, summed per period as ControlLoop sums them.
  const control::Path* path_ = nullptr;
  double path_t_s_ = 0.0;
  double tracking_t_s_ = 0.0;
  std::optional<CheckedTargetNote> adjusted_;
  control::Measurement measurement_{};
  control::Command command_{};
  control::Vec3 target_m_ = control::Vec3::Zero();
  double period_s_ = 0.001;
  std::int64_t ticks_ = 0;
  std::int64_t seq_ = 0;
  bool force_on_ = false;
  std::size_t plan_next_ = 0;
  std::int64_t plan_force_end_seq_ = -1;  // >= 0: a plan's force acts until this sample
  std::vector<AppliedStep> applied_;      // reserved for every step: step() never allocates
};

struct CheckedTarget {
  control::Vec3 target_m = control::Vec3::Zero();     // the point regulated to
  control::JointVars joints{};                        // the model's inverse kinematics of it
  control::Vec3 requested_m = control::Vec3::Zero();  // what was asked (completed to 3 coordinates)
  bool adjusted = false;                              // requested_m was outside, within control::kTargetTolerance_m
  double adjusted_m = 0.0;                            // then its distance to target_m over the regulated coordinates
};

// The target a user asked for, completed and checked: a 1-element target is x only (the other
// coordinates from the rest pose); unregulated coordinates take the model's value. A target
// outside the reachable set by at most control::kTargetTolerance_m is accepted as the nearest
// reachable point (adjusted). Throws std::invalid_argument (non-finite, wrong size) or
// UnreachableTarget.
CheckedTarget checked_target(const control::Preset& preset, const std::vector<double>& target);

// A path checked against the preset's workspace (control::reach_path: every point at most
// control::kPathCheckSpacing_m apart, each within control::kTargetTolerance_m of the reachable
// set) and completed: unregulated coordinates take the model's value (at the centre of a sine or
// circle, at each waypoint). A sine or circle that moves a coordinate the preset does not
// regulate throws std::invalid_argument; an unreachable path throws UnreachablePath. Not
// real-time (about a millisecond per checked point).
control::Path checked_path(const control::Preset& preset, const control::Path& path);

struct ParsedPlan;
// --plan FILE (simulate, tune): read and its shape checked; the problems are kept for the
// complete check (compile_plan). Throws CliError for a file that cannot be read, is not JSON, or
// has problems and no known preset.
ParsedPlan read_plan(const std::string& file);
struct Plan;
struct PlanProblem;
struct CompiledPlan;
// The complete check of a plan read_plan read (with its shape problems) for a headless run on
// preset, with the gains it has: the estimator override applied (apply_estimator_override;
// estimator is the fallback in, the plan's start estimator out), then compile_plan. Throws
// CliError listing every problem, naming the file.
CompiledPlan compile_plan_file(const std::string& file, Plan& plan, std::vector<PlanProblem> shape_problems,
                               const control::Preset& preset, std::optional<control::EstimatorKind> override_kind,
                               control::EstimatorKind& estimator);

// `softarm simulate`: runs, writes the CSV if asked, prints the metrics line on stdout and
// progress on stderr. Returns the process exit code.
int run_simulate(const SimulateOptions& options);

}  // namespace softarm::server
