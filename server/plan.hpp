// Trial plans (README "Trial plans"): a JSON file of timed steps that a trial runs, the same
// headless (`softarm simulate --plan FILE`) and on the server (`POST /api/trials` with "plan").
// One implementation for both: parsing (types, ranges, known fields, times), the complete check
// against a preset (reachability, stability) and the schedule of loop commands, by tick.
// Not real-time; the schedule it makes is what the real-time side applies.
#pragma once

#include <cstddef>
#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "control/params.hpp"
#include "control/path.hpp"
#include "control/types.hpp"
#include "server/api.hpp"
#include "server/control_loop.hpp"

namespace softarm::server {

inline constexpr std::size_t kMaxPlanSteps = 256;
inline constexpr double kMaxPlanDurationS = 86400.0;  // as a trial's duration_s
static_assert(kMaxPlanCommands >= 4 * kMaxPlanSteps,
              "a step makes up to 4 commands (gains, estimator, target or path, force)");

// One problem of a plan. Every problem is reported at once, each naming where it is.
struct PlanProblem {
  int step = -1;      // index into "steps"; -1: the plan itself
  std::string field;  // "duration_s", "target_m", "gains", ...
  std::string message;
};

struct PlanStep {
  double t_s = 0.0;
  std::optional<control::Vec3> target_m;
  std::optional<control::EstimatorKind> estimator;
  std::optional<std::string> rbfnn;        // "paper" | "default": a fresh network of that set
  std::optional<PathRequest> path;         // a moving target from this step (path time 0)
  std::optional<control::Vec3> force_n;    // on the tip (simulated plant only)
  std::optional<double> force_duration_s;  // unset: to the plan's end
  std::map<std::string, double> gains;     // kp, km, kv, alpha, ki: merged into the gains in force
  bool force = false;                      // apply gains that fail the stability check
  Json json;                               // the step as written (its event's payload)
};

struct Plan {
  std::string preset;
  double duration_s = 0.0;
  std::string description;
  std::vector<PlanStep> steps;
  Json json;  // the plan as written (the trial's config)
};

struct ParsedPlan {
  Plan plan;
  std::vector<PlanProblem> problems;  // empty: the plan's shape is valid
};

// Shape, types, ranges, known fields, times increasing and within duration_s. Never throws for
// any JSON value.
ParsedPlan parse_plan(const Json& json);

// What a step leaves in force once applied (the App keeps its settings in step with the loop).
struct PlanSettings {
  std::optional<control::Gains> gains;  // the merged set sent to the loop
  std::optional<control::EstimatorKind> estimator;
  std::optional<std::string> rbfnn;
  std::shared_ptr<const control::Path> path;  // the path it starts, if any
};

struct CompiledPlan {
  std::vector<PlanProblem> problems;  // empty: the plan may run
  // Loop commands in the order they apply, each with at_tick (trial samples from its start) and
  // plan_step set; ticks never decrease.
  std::vector<LoopCommand> schedule;
  std::vector<PlanSettings> settings;  // per step
  // The plan's paths, checked and completed: the schedule's commands point into them, so they
  // must outlive every run of it (and, on the server, the loop's following of the last one).
  std::vector<std::shared_ptr<const control::Path>> paths;
  std::int64_t ticks = 0;  // the trial's length in control periods
};

struct PlanContext {
  const control::Preset* preset = nullptr;                               // the preset the plan runs on
  control::Gains gains;                                                  // the gains in force when it starts
  control::EstimatorKind estimator = control::EstimatorKind::kIntegral;  // in force at its start
  bool simulated = true;                                                 // false: force steps are refused
};

// The complete check against the plan's context: the preset named is the context's, every
// target reachable (the workspace check of checked_target), every path too (checked_path: a
// sine's or circle's centre defaults to the plan's latest target_m, its own step's included, else
// the rest pose), every merged gain set stable
// (control::stability_report, as PUT /api/gains checks it) unless its step says "force": true,
// force steps only on the simulated plant. Then the schedule.
CompiledPlan compile_plan(const Plan& plan, const PlanContext& context);

// Both lists as one, by step (the plan's own problems first), each list's order kept: what a
// caller reports when the plan's shape had problems but its preset is known, so the check ran
// on the steps that parsed.
std::vector<PlanProblem> merge_problems(std::vector<PlanProblem> shape, const std::vector<PlanProblem>& check);

// The estimator a run of the plan starts with, given an override (--estimator, or "estimator"
// of POST /api/trials): the override replaces the estimator of a step at t_s = 0 (so one plan
// runs with either estimator); without one, that step's estimator or `fallback`.
control::EstimatorKind apply_estimator_override(Plan& plan, std::optional<control::EstimatorKind> override_kind,
                                                control::EstimatorKind fallback);

// {"step": index|null, "field", "message"} per problem.
Json plan_problems_json(const std::vector<PlanProblem>& problems);
// One line per problem: "step 2 (t_s 20): gains: ..." or "duration_s: ...".
std::string plan_problems_text(const std::vector<PlanProblem>& problems);

}  // namespace softarm::server
