#include "server/plan.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>
#include <stdexcept>
#include <string_view>

#include "control/presets.hpp"
#include "control/stability.hpp"
#include "control/workspace.hpp"
#include "server/cli.hpp"
#include "server/requests.hpp"
#include "server/simulation.hpp"

namespace softarm::server {
namespace {

constexpr std::string_view kPlanFields[] = {"preset", "duration_s", "steps", "description"};
constexpr std::string_view kStepFields[] = {"t_s",     "target_m",         "estimator", "rbfnn", "path",
                                            "force_n", "force_duration_s", "gains",     "force"};

template <std::size_t N>
std::string allowed_list(const std::string_view (&names)[N]) {
  std::string out;
  for (std::string_view name : names) out += (out.empty() ? "" : ", ") + std::string(name);
  return out;
}

template <std::size_t N>
bool known(const std::string_view (&names)[N], const std::string& key) {
  for (std::string_view name : names)
    if (key == name) return true;
  return false;
}

// The message of an ApiResult error, for a problem that one of the request parsers found.
std::string message_of(const ApiResult& error) {
  const Json& e = error.body["error"];
  return e.contains("message") && e["message"].is_string() ? e["message"].get<std::string>() : "is not valid";
}

std::string format_number(double value) { return Json(value).dump(); }

class Problems {
 public:
  explicit Problems(std::vector<PlanProblem>& out) : out_(out) {}
  void add(int step, std::string field, std::string message) {
    out_.push_back(PlanProblem{step, std::move(field), std::move(message)});
  }
  std::size_t size() const noexcept { return out_.size(); }

 private:
  std::vector<PlanProblem>& out_;
};

// False if the step has no valid time (its order is then not checked).
bool parse_step(const Json& json, int index, PlanStep& step, Problems& problems) {
  step.json = json;
  if (!json.is_object()) {
    problems.add(index, "", "a step must be a JSON object");
    return false;
  }
  for (const auto& item : json.items()) {
    if (!known(kStepFields, item.key()))
      problems.add(index, item.key(), "unknown field (allowed: " + allowed_list(kStepFields) + ")");
  }
  const auto present = [&](const char* key) { return json.contains(key) && !json[key].is_null(); };

  bool time_ok = false;
  if (!present("t_s")) {
    problems.add(index, "t_s", "missing: every step needs its time t_s (s from the plan's start)");
  } else if (!json["t_s"].is_number()) {
    problems.add(index, "t_s", "must be a number (s)");
  } else {
    step.t_s = json["t_s"].get<double>();
    time_ok = std::isfinite(step.t_s) && step.t_s >= 0.0;
    if (!time_ok) problems.add(index, "t_s", "must be a finite number >= 0");
  }
  bool acts = false;
  if (present("target_m")) {
    acts = true;
    const Parsed<TargetRequest> target = parse_target_request(Json{{"target_m", json["target_m"]}});
    if (target)
      step.target_m = target.value().target_m;
    else
      problems.add(index, "target_m", message_of(target.error()));
  }
  if (present("estimator") || present("rbfnn")) {
    acts = true;
    Json request = Json::object();
    request["estimator"] = present("estimator") ? json["estimator"] : Json("integral");
    if (present("rbfnn")) request["rbfnn"] = json["rbfnn"];
    const Parsed<EstimatorRequest> estimator = parse_estimator_request(request);
    if (estimator) {
      if (present("estimator")) step.estimator = estimator.value().estimator;
      step.rbfnn = estimator.value().rbfnn;
    } else {
      const Json& error = estimator.error().body["error"];
      problems.add(index, error.value("field", present("estimator") ? "estimator" : "rbfnn"),
                   message_of(estimator.error()));
    }
  }
  if (present("path")) {
    acts = true;
    Parsed<PathRequest> path = parse_path(json["path"], "path");
    if (!path) {
      problems.add(index, "path", message_of(path.error()));
    } else {
      step.path = std::move(path.value());
      if (present("target_m") && step.path->kind == control::PathKind::kWaypoints)
        problems.add(index, "path", "a waypoints path gives its own points: leave out target_m in its step");
    }
  }
  if (present("force_n")) {
    acts = true;
    const Parsed<DisturbanceRequest> force =
        parse_disturbance_request(Json{{"force_n", json["force_n"]}, {"duration_s", 1.0}});
    if (force)
      step.force_n = force.value().force_n;
    else
      problems.add(index, "force_n", message_of(force.error()));
  }
  if (present("force_duration_s")) {
    if (!present("force_n")) {
      problems.add(index, "force_duration_s", "needs force_n in the same step");
    } else if (!json["force_duration_s"].is_number() || !(json["force_duration_s"].get<double>() > 0.0) ||
               !std::isfinite(json["force_duration_s"].get<double>())) {
      problems.add(index, "force_duration_s", "must be a finite number > 0 (s)");
    } else {
      step.force_duration_s = json["force_duration_s"].get<double>();
    }
  }
  if (present("gains")) {
    acts = true;
    const Json& gains = json["gains"];
    if (gains.is_object() && gains.contains("force")) {
      problems.add(index, "gains.force", "\"force\" belongs to the step, beside \"gains\"");
    } else {
      const Parsed<GainsRequest> request = parse_gains_request(gains);
      if (request)
        step.gains = request.value().gains;
      else
        problems.add(index, "gains", message_of(request.error()));
    }
  }
  if (present("force")) {
    if (!json["force"].is_boolean())
      problems.add(index, "force", "must be true or false");
    else
      step.force = json["force"].get<bool>();
    if (!present("gains")) problems.add(index, "force", "applies to the step's gains: give \"gains\" with it");
  }
  if (!acts) problems.add(index, "", "the step does nothing: give target_m, estimator, rbfnn, path, force_n or gains");
  return time_ok;
}

}  // namespace

ParsedPlan parse_plan(const Json& json) {
  ParsedPlan out;
  Problems problems(out.problems);
  out.plan.json = json;
  if (!json.is_object()) {
    problems.add(-1, "", "a plan must be a JSON object with preset, duration_s and steps");
    return out;
  }
  for (const auto& item : json.items()) {
    if (!known(kPlanFields, item.key()))
      problems.add(-1, item.key(), "unknown field (allowed: " + allowed_list(kPlanFields) + ")");
  }
  if (!json.contains("preset") || !json["preset"].is_string()) {
    problems.add(
        -1, "preset", "missing or not a string: name the preset the plan is for (" + [] {
          std::string names;
          for (const std::string& n : control::preset_names()) names += (names.empty() ? "" : ", ") + n;
          return names;
        }() + ")");
  } else {
    out.plan.preset = json["preset"].get<std::string>();
    if (!control::find_preset(out.plan.preset)) problems.add(-1, "preset", "unknown preset '" + out.plan.preset + "'");
  }
  bool have_duration = false;
  if (!json.contains("duration_s") || !json["duration_s"].is_number()) {
    problems.add(-1, "duration_s", "missing or not a number: the plan's length (s)");
  } else {
    out.plan.duration_s = json["duration_s"].get<double>();
    if (!std::isfinite(out.plan.duration_s) || !(out.plan.duration_s > 0.0) || out.plan.duration_s > kMaxPlanDurationS)
      problems.add(-1, "duration_s", "must be in (0, " + format_number(kMaxPlanDurationS) + "] s");
    else
      have_duration = true;
  }
  if (json.contains("description") && !json["description"].is_string())
    problems.add(-1, "description", "must be a string");
  else if (json.contains("description"))
    out.plan.description = json["description"].get<std::string>();
  if (!json.contains("steps") || !json["steps"].is_array()) {
    problems.add(-1, "steps", "missing or not an array of steps");
    return out;
  }
  const Json& steps = json["steps"];
  if (steps.empty()) problems.add(-1, "steps", "a plan needs at least one step");
  if (steps.size() > kMaxPlanSteps) {
    problems.add(-1, "steps",
                 "at most " + std::to_string(kMaxPlanSteps) + " steps, got " + std::to_string(steps.size()));
    return out;
  }
  out.plan.steps.resize(steps.size());
  int last_timed = -1;  // the latest step before this one with a valid time
  for (std::size_t i = 0; i < steps.size(); ++i) {
    const int index = static_cast<int>(i);
    PlanStep& step = out.plan.steps[i];
    if (!parse_step(steps[i], index, step, problems)) continue;
    if (last_timed >= 0 && step.t_s <= out.plan.steps[static_cast<std::size_t>(last_timed)].t_s)
      problems.add(index, "t_s",
                   "times must increase: " + format_number(step.t_s) + " s is not after step " +
                       std::to_string(last_timed) + "'s " +
                       format_number(out.plan.steps[static_cast<std::size_t>(last_timed)].t_s) + " s");
    last_timed = index;
    if (have_duration && step.t_s >= out.plan.duration_s)
      problems.add(index, "t_s",
                   format_number(step.t_s) + " s is not within the plan's duration_s of " +
                       format_number(out.plan.duration_s) + " s");
    if (have_duration && step.force_duration_s && step.t_s + *step.force_duration_s > out.plan.duration_s + 1e-9)
      problems.add(index, "force_duration_s",
                   "the force would last past the plan's end (" + format_number(step.t_s + *step.force_duration_s) +
                       " s > " + format_number(out.plan.duration_s) + " s)");
  }
  return out;
}

control::EstimatorKind apply_estimator_override(Plan& plan, std::optional<control::EstimatorKind> override_kind,
                                                control::EstimatorKind fallback) {
  PlanStep* first = !plan.steps.empty() && plan.steps.front().t_s == 0.0 ? &plan.steps.front() : nullptr;
  if (!override_kind) return first && first->estimator ? *first->estimator : fallback;
  if (first && first->estimator) {
    first->estimator = *override_kind;
    first->json["estimator"] = control::to_string(*override_kind);
    if (plan.json.is_object() && plan.json.contains("steps"))
      plan.json["steps"][0]["estimator"] = first->json["estimator"];
  }
  return *override_kind;
}

CompiledPlan compile_plan(const Plan& plan, const PlanContext& context) {
  CompiledPlan out;
  Problems problems(out.problems);
  if (context.preset == nullptr) throw std::invalid_argument("compile_plan: no preset");
  const control::Preset& preset = *context.preset;
  if (plan.preset != preset.name)
    problems.add(-1, "preset", "the plan is for " + plan.preset + ", this run's preset is " + preset.name);
  const double period_s = preset.control_period_s;
  out.ticks = std::max<std::int64_t>(1, std::llround(plan.duration_s / period_s));
  out.settings.resize(plan.steps.size());
  control::Gains gains = context.gains;
  control::EstimatorKind estimator = context.estimator;
  control::Vec3 target = control::rest_tip(preset);  // the plan's latest point target
  for (std::size_t i = 0; i < plan.steps.size(); ++i) {
    const PlanStep& step = plan.steps[i];
    const int index = static_cast<int>(i);
    LoopCommand base;
    base.at_tick = std::llround(step.t_s / period_s);
    base.plan_step = index;
    if (!step.gains.empty()) {
      const control::Gains merged = apply_gains(gains, step.gains);
      const control::StabilityReport report =
          control::stability_report(merged, preset.model, preset.sigma_min, preset.sigma_dot_max);
      if (!report.ok && !step.force) {
        std::string failing;
        for (const control::Inequality& q : report.inequalities)
          if (q.gating && !q.holds) failing += (failing.empty() ? "" : ", ") + q.id;
        problems.add(index, "gains",
                     "the merged gains fail the stability conditions (" + failing +
                         "); add \"force\": true to the step to apply them anyway");
      }
      gains = merged;
      LoopCommand c = base;
      c.kind = LoopCommand::Kind::kGains;
      c.gains = gains;
      out.schedule.push_back(c);
      out.settings[i].gains = gains;
    }
    if (step.estimator || step.rbfnn) {
      if (step.estimator) estimator = *step.estimator;
      LoopCommand c = base;
      c.kind = LoopCommand::Kind::kEstimator;
      c.estimator = estimator;
      if (step.rbfnn) c.rbfnn_set = control::rbfnn_set_from_string(*step.rbfnn);
      out.schedule.push_back(c);
      out.settings[i].estimator = estimator;
      out.settings[i].rbfnn = step.rbfnn;
    }
    if (step.target_m) {
      try {
        const CheckedTarget checked =
            checked_target(preset, {step.target_m->x(), step.target_m->y(), step.target_m->z()});
        target = checked.target_m;
        // With a path in the same step the target is its centre, not a command of its own.
        if (!step.path) {
          LoopCommand c = base;
          c.kind = LoopCommand::Kind::kTarget;
          c.vec = checked.target_m;
          c.joints = checked.joints;
          c.has_joints = true;
          out.schedule.push_back(c);
        }
      } catch (const std::exception& e) {  // UnreachableTarget (names the nearest point), invalid_argument
        problems.add(index, "target_m", e.what());
      }
    }
    if (step.path) {
      try {
        auto path = std::make_shared<const control::Path>(checked_path(preset, make_path(*step.path, target)));
        LoopCommand c = base;
        c.kind = LoopCommand::Kind::kTarget;
        c.path = path.get();
        c.vec = path->at(0.0);
        out.schedule.push_back(c);
        out.settings[i].path = path;
        out.paths.push_back(std::move(path));
      } catch (const std::exception& e) {  // UnreachablePath (time, point, nearest), invalid_argument
        problems.add(index, "path", e.what());
      }
    }
    if (step.force_n) {
      if (!context.simulated) {
        problems.add(index, "force_n", "a disturbance needs the simulated plant (this server drives hardware)");
      } else {
        LoopCommand c = base;
        c.kind = LoopCommand::Kind::kForce;
        c.vec = *step.force_n;
        // To the plan's end at most: the force never outlives the trial.
        c.duration_s = step.force_duration_s.value_or(plan.duration_s - step.t_s);
        out.schedule.push_back(c);
      }
    }
  }
  if (out.schedule.size() > kMaxPlanCommands)
    problems.add(-1, "steps", "the plan makes more than " + std::to_string(kMaxPlanCommands) + " commands");
  if (!out.problems.empty()) out.schedule.clear();
  return out;
}

std::vector<PlanProblem> merge_problems(std::vector<PlanProblem> shape, const std::vector<PlanProblem>& check) {
  shape.insert(shape.end(), check.begin(), check.end());
  std::stable_sort(shape.begin(), shape.end(),
                   [](const PlanProblem& a, const PlanProblem& b) { return a.step < b.step; });
  return shape;
}

Json plan_problems_json(const std::vector<PlanProblem>& problems) {
  Json out = Json::array();
  for (const PlanProblem& p : problems)
    out.push_back(
        Json{{"step", p.step >= 0 ? Json(p.step) : Json(nullptr)}, {"field", p.field}, {"message", p.message}});
  return out;
}

std::string plan_problems_text(const std::vector<PlanProblem>& problems) {
  std::string out;
  for (const PlanProblem& p : problems) {
    if (!out.empty()) out += '\n';
    if (p.step >= 0) out += "step " + std::to_string(p.step) + ": ";
    if (!p.field.empty()) out += p.field + ": ";
    out += p.message;
  }
  return out;
}

}  // namespace softarm::server
