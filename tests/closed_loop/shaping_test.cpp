// Reference shaping (issue 11, 2c) in closed loop on the simulated plant, with tracker noise,
// latency and regulators: the step the issue saw whip fma-2 (11 mm in x from rest), off and on,
// and the off/on tables of the README (ShapingTable, run by hand: see the README's "Reference
// shaping").
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <vector>

#include "control/presets.hpp"
#include "control/workspace.hpp"
#include "server/simulation.hpp"
#include "server/sweep.hpp"
#include "tests/closed_loop/model_tip.hpp"

namespace softarm {
namespace {

using control::Vec3;

struct StepRun {
  Vec3 target_m = Vec3::Zero();
  Vec3 start_m = Vec3::Zero();
  double overshoot_x_m = 0.0;  // true tip beyond the target along the step's x
  double dip_y_m = 0.0;        // true tip below the target's y (and below the start's)
  double settle_s = 0.0;       // last time the true tip was outside 1 mm of the target
  double final_error_m = 0.0;
};

// The dashboard's case: the arm held at its rest pose (the server's target at start) until it has
// settled, then a step to the reachable point nearest `wanted` (the dashboard's "go to nearest").
// Figures of the true tip from the step on.
constexpr double kSettle_s = 6.0;

StepRun step_from_rest(const control::Preset& preset, const Vec3& wanted, double duration_s) {
  server::RunSpec spec;
  spec.preset = preset;
  spec.duration_s = kSettle_s + duration_s;
  server::SimulatedRun run(spec);
  StepRun out;
  control::Sample s;
  bool stepped = false;
  double error_m = 0.0;
  while (!run.done()) {
    if (!stepped && run.ticks() > 0 && s.t_s >= kSettle_s - 0.5 * run.period_s()) {
      run.set_target(control::reach(preset, wanted).nearest_m);
      out.target_m = run.target();
      out.start_m = s.true_tip_m;
      stepped = true;
    }
    run.step(s);
    if (!stepped) continue;
    const Vec3 tip = s.true_tip_m;
    const double sign = out.target_m.x() >= out.start_m.x() ? 1.0 : -1.0;
    out.overshoot_x_m = std::max(out.overshoot_x_m, sign * (tip.x() - out.target_m.x()));
    out.dip_y_m = std::max(out.dip_y_m, std::min(out.target_m.y(), out.start_m.y()) - tip.y());
    error_m = (tip - out.target_m).norm();
    if (error_m > 1e-3) out.settle_s = s.t_s - kSettle_s;
  }
  out.final_error_m = error_m;
  return out;
}

TEST(Shaping, Fma2ElevenMillimetreStepInXWhipsWithoutShapingAndNotWithIt) {
  control::Preset preset = *control::find_preset("fma-2");
  const Vec3 rest = control::rest_tip(preset);
  const Vec3 wanted(rest.x() + 0.011, rest.y(), rest.z());
  preset.shaping = false;
  const StepRun off = step_from_rest(preset, wanted, 8.0);
  preset.shaping = true;
  const StepRun on = step_from_rest(preset, wanted, 8.0);
  const double step_m = std::abs(off.target_m.x() - off.start_m.x());
  std::printf("fma-2 step to (%.2f, %.2f, %.2f) mm from (%.2f, %.2f, %.2f) mm, x step %.2f mm\n",
              1e3 * off.target_m.x(), 1e3 * off.target_m.y(), 1e3 * off.target_m.z(), 1e3 * off.start_m.x(),
              1e3 * off.start_m.y(), 1e3 * off.start_m.z(), 1e3 * step_m);
  for (const auto& [name, r] : {std::pair{"off", off}, std::pair{"on", on}})
    std::printf("  shaping %-3s: x overshoot %.2f mm (%.0f %%), y dip %.2f mm, settle (1 mm) %.2f s, final %.3f mm\n",
                name, 1e3 * r.overshoot_x_m, 100.0 * r.overshoot_x_m / step_m, 1e3 * r.dip_y_m, r.settle_s,
                1e3 * r.final_error_m);
  EXPECT_GT(step_m, 0.008) << "the step is the issue's (about 11 mm in x)";
  // Bound: 10 % of the step (the goal). Off it whips well past it.
  EXPECT_GT(off.overshoot_x_m, 0.1 * step_m);
  EXPECT_LT(on.overshoot_x_m, 0.1 * step_m);
  EXPECT_LT(on.final_error_m, 1e-3);
}

// fma-1 at (9, ., 0) mm, settled, then a 4 mm step in z to (9, ., 4) mm (fig4a's point): the
// true tip's z beyond the new target, and the time after the step until it stays within 1 mm.
struct ZStep {
  double overshoot_z_m = 0.0;
  double settle_s = 0.0;
  double final_error_m = 0.0;
};

ZStep fma1_z_step(const control::Preset& preset, control::EstimatorKind estimator) {
  server::RunSpec spec;
  spec.preset = preset;
  spec.estimator = estimator;
  spec.target_m = Vec3(0.009, 0.0, 0.0);
  spec.duration_s = 20.0;
  server::SimulatedRun run(spec);
  control::Sample s;
  ZStep out;
  double error_m = 0.0;
  bool stepped = false;
  while (!run.done()) {
    if (!stepped && run.regulator().target().z() == 0.0 && s.t_s >= 9.999) {
      run.set_target(Vec3(0.009, 0.0, 0.004));
      stepped = true;
    }
    run.step(s);
    if (!stepped) continue;
    const Vec3 target = run.target();
    out.overshoot_z_m = std::max(out.overshoot_z_m, s.true_tip_m.z() - target.z());
    error_m = (s.true_tip_m - target).norm();
    if (error_m > 1e-3) out.settle_s = s.t_s - 10.0;
  }
  out.final_error_m = error_m;
  return out;
}

// How the bounds were chosen: candidates on the two steps (printed; run by hand).
TEST(ShapingTable, DISABLED_CandidateBounds) {
  // 0, 0: shaping off.
  const std::pair<double, double> candidates[] = {{0.0, 0.0},   {0.005, 0.01}, {0.01, 0.02}, {0.01, 0.05},
                                                  {0.02, 0.05}, {0.02, 0.1},   {0.05, 0.2}};
  for (const auto& [speed, accel] : candidates) {
    control::Preset two = *control::find_preset("fma-2");
    two.shaping = speed > 0.0;
    two.shaping_limits = control::ShapingLimits{speed, accel};
    const Vec3 rest = control::rest_tip(two);
    const StepRun x = step_from_rest(two, Vec3(rest.x() + 0.011, rest.y(), rest.z()), 8.0);
    const double step_m = std::abs(x.target_m.x() - x.start_m.x());
    control::Preset one = *control::find_preset("fma-1");
    one.shaping = two.shaping;
    one.shaping_limits = two.shaping_limits;
    const ZStep zi = fma1_z_step(one, control::EstimatorKind::kIntegral);
    const ZStep zr = fma1_z_step(one, control::EstimatorKind::kRbfnn);
    std::printf(
        "speed %.3f m/s accel %.3f m/s^2: fma-2 x step overshoot %.0f %% dip y %.2f mm settle %.2f s | "
        "fma-1 z step integral %.0f %% %.2f s, rbfnn %.0f %% %.2f s (final %.2f mm)\n",
        speed, accel, 100.0 * x.overshoot_x_m / step_m, 1e3 * x.dip_y_m, x.settle_s, 100.0 * zi.overshoot_z_m / 0.004,
        zi.settle_s, 100.0 * zr.overshoot_z_m / 0.004, zr.settle_s, 1e3 * zr.final_error_m);
    std::fflush(stdout);
  }
}

// --- the README's tables ---------------------------------------------------------------------

std::vector<Vec3> fma1_grid(const control::Preset& p) {
  std::vector<Vec3> out;
  for (double th : {0.3, 0.6, 0.9, 1.2, 1.35})
    for (double phi : {-1.2, -0.8, -0.4, 0.0, 0.4, 0.8, 1.2}) out.push_back(testing::model_tip(p, th, phi));
  return out;
}

std::vector<Vec3> fma2_grids(const control::Preset& p) {
  std::vector<Vec3> out;
  for (double th1 : {0.2, 0.5, 0.8, 1.1})
    for (double th2 : {0.2, 0.5, 0.8, 1.1}) out.push_back(testing::model_tip(p, th1, 0.5, th2));
  for (double th1 : {0.2, 0.6, 1.0})
    for (double th2 : {-0.6, 0.3, 0.9})
      for (double phi1 : {-0.6, 0.6}) out.push_back(testing::model_tip(p, th1, phi1, th2));
  return out;
}

double quantile(std::vector<double> v, double q) {
  std::erase_if(v, [](double x) { return std::isnan(x); });
  if (v.empty()) return std::nan("");
  std::sort(v.begin(), v.end());
  const double at = q * static_cast<double>(v.size() - 1);
  const std::size_t lo = static_cast<std::size_t>(std::floor(at));
  const std::size_t hi = std::min(v.size() - 1, lo + 1);
  return v[lo] + (at - static_cast<double>(lo)) * (v[hi] - v[lo]);
}

void table(const char* name, const std::vector<Vec3>& targets, double duration_s) {
  for (auto kind : {control::EstimatorKind::kIntegral, control::EstimatorKind::kRbfnn}) {
    for (bool shaping : {false, true}) {
      server::SweepSettings settings;
      settings.preset = *control::find_preset(name);
      settings.preset.shaping = shaping;
      settings.duration_s = duration_s;
      std::vector<server::SweepRun> runs;
      for (std::size_t i = 0; i < targets.size(); ++i) {
        server::SweepRun run;
        run.index = i;
        run.target_index = static_cast<int>(i);
        run.target_m = targets[i];
        run.estimator = kind;
        run.estimator_label = control::to_string(kind);
        runs.push_back(run);
      }
      const auto results = server::run_sweep(settings, runs, 0);
      std::vector<double> overshoot, settle;
      int reached = 0;
      for (const auto& r : results) {
        overshoot.push_back(r.overshoot_pct);
        settle.push_back(r.reached ? r.settle_s : std::nan(""));
        reached += r.reached ? 1 : 0;
      }
      std::printf("| %s | %s | %s | %.1f %% | %.1f %% | %.2f s | %d / %zu |\n", name, control::to_string(kind),
                  shaping ? "on" : "off", quantile(overshoot, 0.5), quantile(overshoot, 0.9), quantile(settle, 0.5),
                  reached, results.size());
      std::fflush(stdout);
    }
  }
}

// The README's grids (fma-1: 5 x 7, 12 s; fma-2: the 4 x 4 map and the test grid, 20 s), from
// the plant at rest, scored by the sweep engine.
TEST(ShapingTable, DISABLED_Fma1Grid) {
  std::printf("| preset | estimator | shaping | median overshoot | p90 overshoot | median settle (1 mm) | reached |\n");
  table("fma-1", fma1_grid(*control::find_preset("fma-1")), 12.0);
}

TEST(ShapingTable, DISABLED_Fma2Grids) {
  std::printf("| preset | estimator | shaping | median overshoot | p90 overshoot | median settle (1 mm) | reached |\n");
  table("fma-2", fma2_grids(*control::find_preset("fma-2")), 20.0);
}

}  // namespace
}  // namespace softarm
