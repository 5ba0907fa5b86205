// Trial plans (server/plan.hpp): the shape check names every problem at once, the complete check
// against a preset refuses unreachable targets and unstable gains (unless forced), and the
// schedule puts each step's commands at its tick.
#include <gtest/gtest.h>

#include <algorithm>
#include <string>

#include "control/presets.hpp"
#include "control/workspace.hpp"
#include "server/plan.hpp"
#include "server/simulation.hpp"

namespace softarm::server {
namespace {

bool has_problem(const std::vector<PlanProblem>& problems, int step, const std::string& field) {
  return std::any_of(problems.begin(), problems.end(),
                     [&](const PlanProblem& p) { return p.step == step && p.field == field; });
}

std::string listed(const std::vector<PlanProblem>& problems) { return plan_problems_text(problems); }

// The issue's example plan, without its path step.
Json example_plan() {
  return Json::parse(R"({"preset": "fma-1", "duration_s": 40, "steps": [
    {"t_s": 0,  "target_m": [0.005, 0.0, 0.003], "estimator": "integral"},
    {"t_s": 10, "estimator": "rbfnn", "rbfnn": "default"},
    {"t_s": 30, "force_n": [0.005, 0, 0], "force_duration_s": 2},
    {"t_s": 35, "gains": {"kp": 0.3}}]})");
}

control::Vec3 reachable_fma1_target() {
  const control::Preset preset = *control::find_preset("fma-1");
  control::Vec3 t = control::rest_tip(preset);
  return control::reach(preset, control::Vec3(0.008, t.y(), 0.004)).nearest_m;
}

TEST(Plan, TheIssuesExampleParsesAndCompilesToItsTicks) {
  Json json = example_plan();
  const control::Vec3 target = reachable_fma1_target();
  json["steps"][0]["target_m"] = Json::array({target.x(), target.y(), target.z()});
  const ParsedPlan parsed = parse_plan(json);
  ASSERT_TRUE(parsed.problems.empty()) << listed(parsed.problems);
  ASSERT_EQ(parsed.plan.steps.size(), 4u);
  const control::Preset preset = *control::find_preset("fma-1");
  const CompiledPlan compiled =
      compile_plan(parsed.plan, PlanContext{&preset, preset.gains, control::EstimatorKind::kIntegral, true});
  ASSERT_TRUE(compiled.problems.empty()) << listed(compiled.problems);
  EXPECT_EQ(compiled.ticks, 40000);
  // step 0: estimator, target; 1: estimator (fresh default set); 2: force; 3: gains.
  ASSERT_EQ(compiled.schedule.size(), 5u);
  EXPECT_EQ(compiled.schedule[0].kind, LoopCommand::Kind::kEstimator);
  EXPECT_EQ(compiled.schedule[1].kind, LoopCommand::Kind::kTarget);
  EXPECT_EQ(compiled.schedule[1].at_tick, 0);
  EXPECT_TRUE(compiled.schedule[1].has_joints);
  EXPECT_EQ(compiled.schedule[2].kind, LoopCommand::Kind::kEstimator);
  EXPECT_EQ(compiled.schedule[2].rbfnn_set, control::RbfnnSet::kDefault);
  EXPECT_EQ(compiled.schedule[2].at_tick, 10000);
  EXPECT_EQ(compiled.schedule[3].kind, LoopCommand::Kind::kForce);
  EXPECT_DOUBLE_EQ(compiled.schedule[3].duration_s, 2.0);
  EXPECT_EQ(compiled.schedule[4].kind, LoopCommand::Kind::kGains);
  EXPECT_EQ(compiled.schedule[4].plan_step, 3);
  EXPECT_DOUBLE_EQ(compiled.schedule[4].gains.kp, 0.3);
  EXPECT_DOUBLE_EQ(compiled.schedule[4].gains.km, preset.gains.km);  // merged into the gains in force
  ASSERT_TRUE(compiled.settings[3].gains);
  EXPECT_EQ(compiled.settings[1].estimator, control::EstimatorKind::kRbfnn);
}

TEST(Plan, EveryShapeProblemComesBackAtOnce) {
  const Json json = Json::parse(R"({"preset": "fma-9", "duration_s": 10, "colour": "red", "steps": [
    {"t_s": 0, "target_m": [0.1, 0.2]},
    {"t_s": 5, "estimator": "kalman", "speed": 3},
    {"t_s": 4, "gains": {"kp": -1}},
    {"t_s": 12, "force_n": [2, 0, 0]},
    {"t_s": 6, "force": true},
    {"t_s": 7, "force_duration_s": 1},
    {"target_m": [0, 0, 0]},
    {"t_s": 8}]})");
  const ParsedPlan parsed = parse_plan(json);
  const auto& p = parsed.problems;
  EXPECT_TRUE(has_problem(p, -1, "preset")) << listed(p);
  EXPECT_TRUE(has_problem(p, -1, "colour")) << listed(p);
  EXPECT_TRUE(has_problem(p, 0, "target_m")) << listed(p);
  EXPECT_TRUE(has_problem(p, 1, "estimator")) << listed(p);
  EXPECT_TRUE(has_problem(p, 1, "speed")) << listed(p);
  EXPECT_TRUE(has_problem(p, 2, "gains")) << listed(p);
  EXPECT_TRUE(has_problem(p, 2, "t_s")) << listed(p);      // 4 s after 5 s
  EXPECT_TRUE(has_problem(p, 3, "force_n")) << listed(p);  // |F| > 1 N
  EXPECT_TRUE(has_problem(p, 3, "t_s")) << listed(p);      // after the plan's end
  EXPECT_TRUE(has_problem(p, 4, "force")) << listed(p);    // force without gains
  EXPECT_TRUE(has_problem(p, 5, "force_duration_s")) << listed(p);
  EXPECT_TRUE(has_problem(p, 6, "t_s")) << listed(p);
  EXPECT_TRUE(has_problem(p, 7, "")) << listed(p);  // does nothing
  EXPECT_GE(p.size(), 13u);
}

TEST(Plan, NotAnObjectOrWithoutStepsIsAProblemNotAnException) {
  for (const char* text :
       {R"([])", R"("plan")", R"({})", R"({"preset":"fma-1","duration_s":1,"steps":{}})",
        R"({"preset":"fma-1","duration_s":1,"steps":[]})", R"({"preset":"fma-1","duration_s":1,"steps":[3]})"}) {
    const ParsedPlan parsed = parse_plan(Json::parse(text));
    EXPECT_FALSE(parsed.problems.empty()) << text;
  }
}

TEST(Plan, TheCompleteCheckRefusesUnreachableTargetsAndUnstableGainsUnlessForced) {
  const control::Preset preset = *control::find_preset("fma-1");
  const Json json = Json::parse(R"({"preset": "fma-1", "duration_s": 10, "steps": [
    {"t_s": 0, "target_m": [0.5, 0.0, 0.5]},
    {"t_s": 1, "gains": {"km": 1, "alpha": 1}},
    {"t_s": 2, "gains": {"km": 1}, "force": true},
    {"t_s": 3, "target_m": [0.2, 0.0, 0.0]}]})");
  const ParsedPlan parsed = parse_plan(json);
  ASSERT_TRUE(parsed.problems.empty()) << listed(parsed.problems);
  const CompiledPlan compiled =
      compile_plan(parsed.plan, PlanContext{&preset, preset.gains, control::EstimatorKind::kIntegral, true});
  const auto& p = compiled.problems;
  EXPECT_TRUE(has_problem(p, 0, "target_m")) << listed(p);
  EXPECT_NE(p.front().message.find("nearest reachable point"), std::string::npos) << listed(p);
  EXPECT_TRUE(has_problem(p, 1, "gains")) << listed(p);   // km R = 0.03 < 1/3: (23a) fails
  EXPECT_FALSE(has_problem(p, 2, "gains")) << listed(p);  // forced
  EXPECT_TRUE(has_problem(p, 3, "target_m")) << listed(p);
  EXPECT_EQ(p.size(), 3u) << listed(p);
  EXPECT_TRUE(compiled.schedule.empty());
}

TEST(Plan, AnotherPresetOrAForceOnHardwareIsRefused) {
  const control::Preset preset = *control::find_preset("fma-2");
  const ParsedPlan parsed = parse_plan(example_plan());
  ASSERT_TRUE(parsed.problems.empty()) << listed(parsed.problems);
  const CompiledPlan compiled =
      compile_plan(parsed.plan, PlanContext{&preset, preset.gains, control::EstimatorKind::kIntegral, false});
  EXPECT_TRUE(has_problem(compiled.problems, -1, "preset")) << listed(compiled.problems);
  EXPECT_TRUE(has_problem(compiled.problems, 2, "force_n")) << listed(compiled.problems);
}

TEST(Plan, TheEstimatorOverrideReplacesTheStepAtZero) {
  ParsedPlan parsed = parse_plan(example_plan());
  ASSERT_TRUE(parsed.problems.empty());
  EXPECT_EQ(apply_estimator_override(parsed.plan, std::nullopt, control::EstimatorKind::kRbfnn),
            control::EstimatorKind::kIntegral);  // the step's
  EXPECT_EQ(apply_estimator_override(parsed.plan, control::EstimatorKind::kRbfnn, control::EstimatorKind::kIntegral),
            control::EstimatorKind::kRbfnn);
  EXPECT_EQ(parsed.plan.steps[0].estimator, control::EstimatorKind::kRbfnn);
  EXPECT_EQ(parsed.plan.json["steps"][0]["estimator"], "rbfnn");
  EXPECT_EQ(parsed.plan.steps[1].estimator, control::EstimatorKind::kRbfnn);  // later steps keep theirs
}

// Headless, the schedule applies at its ticks: the target and estimator columns change at the
// sample of each step's t_s, not one earlier or later.
TEST(Plan, ARunAppliesEachStepAtTheSampleOfItsTime) {
  const control::Preset preset = *control::find_preset("fma-1");
  const control::Vec3 target = reachable_fma1_target();
  Json json = Json::parse(R"({"preset": "fma-1", "duration_s": 1.0, "steps": [
    {"t_s": 0.25, "target_m": [0, 0, 0]}, {"t_s": 0.5, "estimator": "rbfnn"}]})");
  json["steps"][0]["target_m"] = Json::array({target.x(), target.y(), target.z()});
  const ParsedPlan parsed = parse_plan(json);
  ASSERT_TRUE(parsed.problems.empty()) << listed(parsed.problems);
  CompiledPlan compiled =
      compile_plan(parsed.plan, PlanContext{&preset, preset.gains, control::EstimatorKind::kIntegral, true});
  ASSERT_TRUE(compiled.problems.empty()) << listed(compiled.problems);
  RunSpec spec;
  spec.preset = preset;
  spec.duration_s = 1.0;
  spec.plan = compiled.schedule;
  SimulatedRun run(spec);
  control::Sample s;
  const control::Vec3 rest = control::rest_tip(preset);
  while (!run.done()) {
    run.step(s);
    const bool moved = s.seq >= 250;
    EXPECT_NEAR((s.target_m - (moved ? target : rest)).norm(), 0.0, 1e-12) << "sample " << s.seq;
    EXPECT_EQ(s.estimator, s.seq >= 500 ? control::EstimatorKind::kRbfnn : control::EstimatorKind::kIntegral)
        << "sample " << s.seq;
    if (::testing::Test::HasFailure()) break;
  }
  ASSERT_EQ(run.applied_steps().size(), 2u);
  EXPECT_DOUBLE_EQ(run.applied_steps()[0].t_s, 0.25);
  EXPECT_DOUBLE_EQ(run.applied_steps()[1].t_s, 0.5);
}

}  // namespace
}  // namespace softarm::server
