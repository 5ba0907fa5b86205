// softarm tune's search (server/tune.hpp): every gain set it runs is certified by (23a)/(23b),
// the tuned cost is never worse than the preset's, the result does not depend on the number of
// worker threads, and a plan scenario is scored step by step on the sweep engine.
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>

#include "control/presets.hpp"
#include "server/plan.hpp"
#include "server/tune.hpp"
#include "tests/closed_loop/model_tip.hpp"

namespace softarm {
namespace {

server::TuneSettings paper_sim_settings(int budget) {
  server::TuneSettings s;
  s.sweep.preset = *control::find_preset("paper-sim");
  s.sweep.duration_s = 20.0;
  s.targets = server::default_tune_targets(s.sweep.preset);
  s.budget_runs = budget;
  return s;
}

TEST(Tune, EveryEvaluatedGainSetIsCertifiedAndTheResultIsNoWorseThanThePreset) {
  server::TuneSettings settings = paper_sim_settings(40);
  ASSERT_EQ(settings.targets.size(), 2u);
  ASSERT_TRUE(server::tune_report(settings.sweep.preset, settings.sweep.preset.gains).ok);
  std::size_t calls = 0;
  const server::TuneResult r = server::run_tune(settings, [&](const server::TuneProgress& p) {
    ++calls;
    EXPECT_LE(p.runs_done, p.runs_total);
  });
  EXPECT_GT(calls, 0u);
  ASSERT_GE(r.evaluated.size(), 10u);  // the preset, the coarse sample, refinement
  EXPECT_LE(r.runs, 40u);
  EXPECT_EQ(r.runs, r.evaluated.size() * settings.targets.size());
  for (const server::TuneCandidate& c : r.evaluated) {
    // Recomputed here, not taken from the candidate's flag.
    const control::StabilityReport report = server::tune_report(settings.sweep.preset, c.gains);
    EXPECT_TRUE(report.ok) << "kp " << c.gains.kp << " km " << c.gains.km << " kv " << c.gains.kv << " alpha "
                           << c.gains.alpha << " ki " << c.gains.ki;
    EXPECT_TRUE(c.certified);
  }
  EXPECT_GT(r.rejected, 0u);  // the box holds points that fail (23a)/(23b); none of them ran
  EXPECT_TRUE(std::isfinite(r.preset_cost));
  EXPECT_LE(r.best_cost, r.preset_cost);
  EXPECT_TRUE(r.best_report.ok);
  EXPECT_EQ(r.evaluated.front().gains.kp, settings.sweep.preset.gains.kp);  // the preset first
  ASSERT_EQ(r.before.size(), 2u);
  ASSERT_EQ(r.after.size(), 2u);
  double mean = 0.0;
  for (double c : r.after_costs) mean += c / 2.0;
  EXPECT_DOUBLE_EQ(mean, r.best_cost);
}

TEST(Tune, TheSameResultOnOneOrTwoThreads) {
  server::TuneSettings settings = paper_sim_settings(16);
  settings.jobs = 1;
  const server::TuneResult one = server::run_tune(settings);
  settings.jobs = 2;
  const server::TuneResult two = server::run_tune(settings);
  EXPECT_EQ(one.best_cost, two.best_cost);
  EXPECT_EQ(one.best_gains.kp, two.best_gains.kp);
  EXPECT_EQ(one.best_gains.ki, two.best_gains.ki);
  ASSERT_EQ(one.evaluated.size(), two.evaluated.size());
  settings.seed = 2;  // another seed, another sample
  const server::TuneResult other = server::run_tune(settings);
  ASSERT_GE(other.evaluated.size(), 2u);
  EXPECT_NE(other.evaluated[1].gains.kp, one.evaluated[1].gains.kp);
}

TEST(Tune, CancelEndsWithTheBestSoFar) {
  server::TuneSettings settings = paper_sim_settings(400);
  std::atomic<bool> cancel{false};
  const server::TuneResult r = server::run_tune(
      settings,
      [&](const server::TuneProgress& p) {
        if (p.runs_done >= 6) cancel = true;
      },
      &cancel);
  EXPECT_TRUE(r.cancelled);
  EXPECT_LT(r.runs, 40u);
}

TEST(Tune, APlanScenarioIsScoredFromItsLastStep) {
  const control::Preset preset = *control::find_preset("fma-1");
  const control::Vec3 a = testing::model_tip(preset, 0.6, -0.4);
  const control::Vec3 b = testing::model_tip(preset, 0.6, 0.4);
  const server::Json json = {
      {"preset", "fma-1"},
      {"duration_s", 10.0},
      {"steps",
       {{{"t_s", 0.0}, {"target_m", {a.x(), a.y(), a.z()}}}, {{"t_s", 5.0}, {"target_m", {b.x(), b.y(), b.z()}}}}}};
  const server::ParsedPlan parsed = server::parse_plan(json);
  ASSERT_TRUE(parsed.problems.empty()) << server::plan_problems_text(parsed.problems);
  server::CompiledPlan compiled = server::compile_plan(parsed.plan, server::PlanContext{&preset, preset.gains});
  ASSERT_TRUE(compiled.problems.empty()) << server::plan_problems_text(compiled.problems);
  const auto plan = std::make_shared<const server::CompiledPlan>(std::move(compiled));

  server::SweepSettings sweep;
  sweep.preset = preset;
  server::SweepRun run;
  run.plan = plan;
  std::size_t samples = 0;
  run.on_sample = [&](const control::Sample&) { ++samples; };
  const server::SweepResult r = server::run_sweep_case(sweep, run);
  EXPECT_EQ(samples, static_cast<std::size_t>(plan->ticks));  // the plan's length, not duration_s
  ASSERT_TRUE(r.reached) << r.detail << " final error " << r.final_error_m;
  // From the second step (t = 5 s): the integral observer settles it in about a second (README
  // workspace map), measured from the run's start it would be over 5 s.
  EXPECT_GT(r.settle_s, 0.0);
  EXPECT_LT(r.settle_s, 4.0);
  EXPECT_NEAR(r.step_m, (b - a).norm(), 1e-3);  // the last step, from where the tip was
  EXPECT_GT(r.overshoot_pct, 0.0);

  server::TuneSettings settings;
  settings.sweep = sweep;
  settings.plan = plan;
  settings.budget_runs = 4;
  const server::TuneResult t = server::run_tune(settings);
  EXPECT_EQ(t.runs, 4u);
  EXPECT_LE(t.best_cost, t.preset_cost);
  EXPECT_TRUE(std::isfinite(t.preset_cost));
}

TEST(Tune, ACancelledRunEndsWithinASimulatedSecond) {
  server::SweepSettings sweep;
  sweep.preset = *control::find_preset("fma-1");
  sweep.duration_s = 1000.0;
  server::SweepRun run;
  run.target_m = testing::model_tip(sweep.preset, 0.6, 0.3);
  std::size_t samples = 0;
  std::atomic<bool> cancel{false};
  run.on_sample = [&](const control::Sample&) {
    if (++samples == 10) cancel = true;
  };
  const server::SweepResult r = server::run_sweep_case(sweep, run, &cancel);
  EXPECT_EQ(r.failure, server::SweepFailure::kFault);
  EXPECT_EQ(r.detail, "cancelled");
  EXPECT_LE(samples, 1001u);  // checked once a simulated second (fma-1: 1 kHz)
}

}  // namespace
}  // namespace softarm
