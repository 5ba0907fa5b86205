// The paper's experiments (Sect. 4.2) as the shipped plans in docs/plans/ run them, headless as
// `softarm simulate --plan docs/plans/NAME.json --estimator E [--rbfnn SET]` does: the headline
// numbers of README "Reproducing the paper" (Fig. 4 and 5 tables), pinned per estimator. Whole
// plans: paper-fig4a is 20 s of plant time, paper-fig4b 45 s, paper-fig5 30 s (~1.3 s, ~1.5 s and
// ~5 s of CPU each).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <optional>
#include <sstream>
#include <string>

#include "control/presets.hpp"
#include "server/plan.hpp"
#include "server/requests.hpp"
#include "server/simulation.hpp"

#ifndef SOFTARM_SOURCE_DIR
#error "SOFTARM_SOURCE_DIR (the repository, for docs/plans) must be defined by the build"
#endif

namespace softarm {
namespace {

using control::EstimatorKind;

struct Scenario {
  control::RunMetrics metrics;
  double duration_s = 0.0;
};

// As run_simulate does for --plan (estimator override, the preset's gains, the named RBFNN set).
// shaping: unset = the preset's (reference shaping, on for fma-2).
Scenario run_plan(const std::string& name, EstimatorKind estimator, const std::string& rbfnn_set = "default",
                  std::optional<bool> shaping = std::nullopt) {
  std::ifstream in(std::string(SOFTARM_SOURCE_DIR) + "/docs/plans/" + name + ".json");
  std::ostringstream text;
  text << in.rdbuf();
  const server::Parsed<server::Json> json = server::parse_json(text.str());
  EXPECT_TRUE(json.ok()) << name;
  if (!json.ok()) return {};
  server::ParsedPlan parsed = server::parse_plan(json.value());
  EXPECT_TRUE(parsed.problems.empty()) << server::plan_problems_text(parsed.problems);
  control::Preset preset = *control::find_preset(parsed.plan.preset);
  if (shaping) preset.shaping = *shaping;
  server::RunSpec spec;
  spec.preset = preset;
  spec.estimator = server::apply_estimator_override(parsed.plan, estimator, EstimatorKind::kIntegral);
  spec.rbfnn = rbfnn_set == "paper" ? preset.rbfnn_paper : preset.rbfnn_default;
  const server::CompiledPlan compiled =
      server::compile_plan(parsed.plan, server::PlanContext{&preset, preset.gains, spec.estimator, true});
  EXPECT_TRUE(compiled.problems.empty()) << server::plan_problems_text(compiled.problems);
  spec.plan = compiled.schedule;
  spec.duration_s = parsed.plan.duration_s;
  spec.plan_paths = compiled.paths;
  server::SimulatedRun run(spec);
  control::Sample sample;
  while (!run.done()) run.step(sample);
  return Scenario{run.metrics(), spec.duration_s};
}

constexpr int kX = 0;
constexpr int kY = 1;
constexpr int kZ = 2;

TEST(PaperScenarios, Fig4aIntegralSettlesXAndZWithinThreeSeconds) {
  const Scenario s = run_plan("paper-fig4a", EstimatorKind::kIntegral);
  const auto& x = s.metrics.axis[kX];
  const auto& z = s.metrics.axis[kZ];
  EXPECT_FALSE(s.metrics.axis[kY].regulated);
  EXPECT_NEAR(x.settling_time_s, 2.59, 0.3);
  EXPECT_NEAR(z.settling_time_s, 1.11, 0.2);
  EXPECT_NEAR(x.overshoot_pct, 10.0, 2.0);
  EXPECT_NEAR(z.overshoot_pct, 9.8, 2.0);
  EXPECT_LT(x.final_error_m, 0.1e-3);
  EXPECT_LT(z.final_error_m, 0.2e-3);
}

TEST(PaperScenarios, Fig4aRbfnnDefaultSettlesXLateAndLeavesZOffBy06mm) {
  const Scenario s = run_plan("paper-fig4a", EstimatorKind::kRbfnn, "default");
  const auto& x = s.metrics.axis[kX];
  const auto& z = s.metrics.axis[kZ];
  EXPECT_NEAR(x.settling_time_s, 13.3, 1.5);
  EXPECT_LT(x.final_error_m, 0.1e-3);
  EXPECT_TRUE(std::isnan(z.settling_time_s)) << z.settling_time_s;  // never within its band
  EXPECT_NEAR(z.final_error_m, 0.62e-3, 0.2e-3);
}

TEST(PaperScenarios, Fig4aRbfnnPaperSetMissesByMillimetres) {
  const Scenario s = run_plan("paper-fig4a", EstimatorKind::kRbfnn, "paper");
  EXPECT_NEAR(s.metrics.axis[kX].final_error_m, 1.0e-3, 0.4e-3);
  EXPECT_NEAR(s.metrics.axis[kZ].final_error_m, 6.5e-3, 1.5e-3);
  EXPECT_TRUE(std::isnan(s.metrics.axis[kZ].settling_time_s));
}

// Tracking from one period after the path's start (15 s) to the end (45 s).
TEST(PaperScenarios, Fig4bSineOnXTrackedWithinAMillimetreRms) {
  const Scenario i = run_plan("paper-fig4b", EstimatorKind::kIntegral);
  ASSERT_TRUE(i.metrics.tracking.active);
  EXPECT_NEAR(i.metrics.tracking.start_s, 10.0, 1e-9);
  EXPECT_NEAR(i.metrics.tracking.axis[kX].rms_m, 0.68e-3, 0.1e-3);
  EXPECT_NEAR(i.metrics.tracking.axis[kX].max_m, 1.41e-3, 0.25e-3);
  EXPECT_NEAR(i.metrics.tracking.axis[kX].lag_s, 0.49, 0.1);
  EXPECT_NEAR(i.metrics.tracking.axis[kZ].rms_m, 0.34e-3, 0.1e-3);
  const Scenario d = run_plan("paper-fig4b", EstimatorKind::kRbfnn, "default");
  EXPECT_NEAR(d.metrics.tracking.axis[kX].rms_m, 0.64e-3, 0.1e-3);
  EXPECT_NEAR(d.metrics.tracking.axis[kX].lag_s, 0.31, 0.1);
  EXPECT_NEAR(d.metrics.tracking.axis[kZ].rms_m, 0.98e-3, 0.2e-3);
  const Scenario p = run_plan("paper-fig4b", EstimatorKind::kRbfnn, "paper");
  EXPECT_NEAR(p.metrics.tracking.axis[kX].rms_m, 2.55e-3, 0.5e-3);
  EXPECT_NEAR(p.metrics.tracking.axis[kZ].rms_m, 8.0e-3, 1.5e-3);
}

TEST(PaperScenarios, Fig5IntegralSettlesXyzWithinFourSeconds) {
  const Scenario s = run_plan("paper-fig5", EstimatorKind::kIntegral);
  for (int axis : {kX, kY, kZ}) {
    const auto& m = s.metrics.axis[axis];
    EXPECT_NEAR(m.settling_time_s, 3.7, 0.5) << "axis " << axis;
    EXPECT_LT(m.final_error_m, 0.25e-3) << "axis " << axis;
  }
  EXPECT_NEAR(s.metrics.axis[kZ].overshoot_pct, 33.5, 5.0);
}

// Worse than the paper (which reports "a more oscillatory response, erratic on the z axis", but
// regulation): with either set, no axis settles, errors of millimetres to centimetres at 30 s.
// Without reference shaping (the README's fig5 table; shaped: the next test).
TEST(PaperScenarios, Fig5RbfnnDoesNotRegulateEitherSet) {
  const Scenario d = run_plan("paper-fig5", EstimatorKind::kRbfnn, "default", false);
  const Scenario p = run_plan("paper-fig5", EstimatorKind::kRbfnn, "paper", false);
  for (int axis : {kX, kY, kZ}) {
    EXPECT_TRUE(std::isnan(d.metrics.axis[axis].settling_time_s)) << "default, axis " << axis;
    EXPECT_TRUE(std::isnan(p.metrics.axis[axis].settling_time_s)) << "paper, axis " << axis;
  }
  EXPECT_NEAR(d.metrics.axis[kX].final_error_m, 7.3e-3, 2.5e-3);
  EXPECT_NEAR(d.metrics.axis[kY].final_error_m, 19.6e-3, 5e-3);
  EXPECT_NEAR(d.metrics.axis[kZ].final_error_m, 4.4e-3, 2e-3);
  EXPECT_NEAR(p.metrics.axis[kZ].final_error_m, 35.6e-3, 8e-3);
  EXPECT_GT(d.metrics.axis[kY].overshoot_pct, 150.0);
}

// fma-2's default, shaping on: the default RBFNN set ends x 1.0 mm and y 0.8 mm off at 30 s,
// where unshaped it is 7 and 20 mm off; z stays 4.5 mm off and no axis settles.
TEST(PaperScenarios, Fig5RbfnnDefaultSetShapedEndsNearTheTarget) {
  const Scenario d = run_plan("paper-fig5", EstimatorKind::kRbfnn, "default");
  for (int axis : {kX, kY, kZ})
    std::printf("fig5 rbfnn default, shaped: axis %d final error %.2f mm, overshoot %.1f %%, settling %.2f s\n", axis,
                1e3 * d.metrics.axis[axis].final_error_m, d.metrics.axis[axis].overshoot_pct,
                d.metrics.axis[axis].settling_time_s);
  EXPECT_LT(d.metrics.axis[kX].final_error_m, 2.5e-3);
  EXPECT_LT(d.metrics.axis[kY].final_error_m, 2.5e-3);
}

}  // namespace
}  // namespace softarm
