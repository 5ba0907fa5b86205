// A closed-loop run on the simulated plant, as fast as the CPU allows: plant read, controller
// update, plant write (which advances the physics by one control period), one logged sample per
// tick. `softarm simulate`, the closed-loop tests and the benchmarks all drive this one loop.
#pragma once

#include <functional>
#include <limits>
#include <memory>
#include <optional>

#include "control/metrics.hpp"
#include "control/params.hpp"
#include "control/regulator.hpp"
#include "control/types.hpp"
#include "control/workspace.hpp"
#include "hardware/sim_plant.hpp"
#include "server/control_loop.hpp"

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
  std::optional<control::RbfnnParams> rbfnn;   // default: the preset's default set
  std::optional<control::MappingKind> mapping; // default: the preset's
  std::optional<control::Vec3> target_m;       // default: the rest pose
  double duration_s = 10.0;
  std::optional<ForceEvent> force;
  // A trial plan's schedule (compile_plan): applied at its ticks as the server's loop does.
  std::vector<LoopCommand> plan;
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

class SimulatedRun {
 public:
  // Not real-time: builds the plant and the controller, checks the target (throws
  // std::invalid_argument for a non-finite target, UnreachableTarget outside the workspace).
  explicit SimulatedRun(const RunSpec& spec);

  bool done() const noexcept { return seq_ >= ticks_; }
  std::int64_t ticks() const noexcept { return ticks_; }
  // One control tick; writes the logged sample.
  void step(control::Sample& out) noexcept;

  // Not real-time: checks the target (throws as the constructor) and hands it to the controller.
  void set_target(const control::Vec3& target_m);
  control::RunMetrics metrics() const { return metrics_.result(); }
  const control::Regulator& regulator() const noexcept { return *regulator_; }
  control::Regulator& regulator() noexcept { return *regulator_; }
  hardware::SimPlant& plant() noexcept { return *plant_; }
  const control::Vec3& target() const noexcept { return target_m_; }
  double period_s() const noexcept { return period_s_; }
  const std::vector<AppliedStep>& applied_steps() const noexcept { return applied_; }

 private:
  void apply_plan(double t_s) noexcept;

  RunSpec spec_;
  std::unique_ptr<hardware::SimPlant> plant_;
  std::unique_ptr<control::Regulator> regulator_;
  control::MetricsAccumulator metrics_;
  control::Measurement measurement_{};
  control::Command command_{};
  control::Vec3 target_m_ = control::Vec3::Zero();
  double period_s_ = 0.001;
  std::int64_t ticks_ = 0;
  std::int64_t seq_ = 0;
  bool force_on_ = false;
  std::size_t plan_next_ = 0;
  std::int64_t plan_force_end_seq_ = -1;  // >= 0: a plan's force acts until this sample
  std::vector<AppliedStep> applied_;  // reserved for every step: step() never allocates
};

struct CheckedTarget {
  control::Vec3 target_m = control::Vec3::Zero();
  control::JointVars joints{};  // the model's inverse kinematics of it
};

// The target a user asked for, completed and checked: a 1-element target is x only (the other
// coordinates from the rest pose); unregulated coordinates take the model's value. Throws
// std::invalid_argument (non-finite, wrong size) or UnreachableTarget.
CheckedTarget checked_target(const control::Preset& preset, const std::vector<double>& target);

// `softarm simulate`: runs, writes the CSV if asked, prints the metrics line on stdout and
// progress on stderr. Returns the process exit code.
int run_simulate(const SimulateOptions& options);

}  // namespace softarm::server
