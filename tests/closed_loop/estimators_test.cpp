// Every estimator on a small grid per preset, run by the sweep engine as `softarm sweep` runs
// them (tracker noise, latency and regulators on), scored from the true tip. The goal grids of
// issue 11 (README "Estimators") are the disabled test GoalGrids: run it with
// --gtest_also_run_disabled_tests --gtest_filter='*GoalGrids*' to print the README's table.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "control/presets.hpp"
#include "server/sweep.hpp"
#include "tests/closed_loop/model_tip.hpp"

namespace softarm {
namespace {

using control::EstimatorKind;

struct Target {
  double theta1, phi1, theta2;
};

std::vector<server::SweepRun> runs_for(const control::Preset& preset, const std::vector<Target>& targets,
                                       const std::vector<EstimatorKind>& kinds) {
  std::vector<server::SweepRun> runs;
  for (std::size_t t = 0; t < targets.size(); ++t) {
    for (const EstimatorKind kind : kinds) {
      server::SweepRun run;
      run.index = runs.size();
      run.target_index = static_cast<int>(t);
      run.target_m = testing::model_tip(preset, targets[t].theta1, targets[t].phi1, targets[t].theta2);
      run.estimator = kind;
      run.estimator_label = control::to_string(kind);
      runs.push_back(run);
    }
  }
  return runs;
}

double median(std::vector<double> v) {
  v.erase(std::remove_if(v.begin(), v.end(), [](double x) { return !std::isfinite(x); }), v.end());
  if (v.empty()) return std::nan("");
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

// Per estimator over the targets: reached/total, median settle, share of targets settled faster
// than integral (a miss of integral counts as slower), median overshoot, worst final error.
struct Summary {
  int reached = 0;
  int total = 0;
  double median_settle_s = 0.0;
  double faster_share = 0.0;
  double median_overshoot_pct = 0.0;
  double worst_final_m = 0.0;
};

std::vector<Summary> summarise(const std::vector<server::SweepResult>& rows, std::size_t kinds, std::size_t targets) {
  std::vector<Summary> out(kinds);
  for (std::size_t k = 0; k < kinds; ++k) {
    std::vector<double> settle, overshoot;
    int faster = 0;
    for (std::size_t t = 0; t < targets; ++t) {
      const server::SweepResult& r = rows[t * kinds + k];
      const server::SweepResult& integral = rows[t * kinds];
      out[k].total += 1;
      out[k].reached += r.reached ? 1 : 0;
      settle.push_back(r.settle_s);
      overshoot.push_back(r.overshoot_pct);
      out[k].worst_final_m = std::max(out[k].worst_final_m, std::isfinite(r.final_error_m) ? r.final_error_m : 1.0);
      faster += r.reached && (!integral.reached || r.settle_s < integral.settle_s) ? 1 : 0;
    }
    out[k].median_settle_s = median(settle);
    out[k].median_overshoot_pct = median(overshoot);
    out[k].faster_share = static_cast<double>(faster) / static_cast<double>(targets);
  }
  return out;
}

const std::vector<EstimatorKind> kAll = {EstimatorKind::kIntegral, EstimatorKind::kRbfnn, EstimatorKind::kRbfnnResidual,
                                         EstimatorKind::kRbfnnJoint};

std::vector<server::SweepResult> sweep(const control::Preset& preset, double duration_s,
                                       const std::vector<server::SweepRun>& runs) {
  server::SweepSettings settings;
  settings.preset = preset;
  settings.duration_s = duration_s;
  return server::run_sweep(settings, runs, 0);
}

void print(const char* title, const std::vector<server::SweepRun>& runs, const std::vector<server::SweepResult>& rows,
           std::size_t targets) {
  std::printf("%s\n", title);
  for (std::size_t t = 0; t < targets; ++t) {
    std::printf("target %2zu:", t);
    for (std::size_t k = 0; k < kAll.size(); ++k) {
      const server::SweepResult& r = rows[t * kAll.size() + k];
      std::printf("  %s %6.2f s %5.1f %% %6.3f mm", runs[t * kAll.size() + k].estimator_label.c_str(), r.settle_s,
                  r.overshoot_pct, 1e3 * r.final_error_m);
    }
    std::printf("\n");
  }
  const auto s = summarise(rows, kAll.size(), targets);
  for (std::size_t k = 0; k < kAll.size(); ++k)
    std::printf("| %s | %d/%d | %.2f s | %.0f %% | %.1f %% | %.3f mm |\n", control::to_string(kAll[k]), s[k].reached,
                s[k].total, s[k].median_settle_s, 100.0 * s[k].faster_share, s[k].median_overshoot_pct,
                1e3 * s[k].worst_final_m);
}

// --- pinned small grids -------------------------------------------------------------------------

TEST(Estimators, Fma1SmallGridEveryEstimator) {
  const control::Preset preset = *control::find_preset("fma-1");
  const std::vector<Target> targets = {{0.6, -0.4, 0.0}, {0.9, 0.4, 0.0}};
  const auto runs = runs_for(preset, targets, kAll);
  const auto rows = sweep(preset, 12.0, runs);
  print("fma-1 small grid", runs, rows, targets.size());
  // rbfnn-residual removes the plain RBFNN's steady bias on fma-1 (0.4 and 0.9 mm measured)
  for (std::size_t t = 0; t < targets.size(); ++t)
    EXPECT_LT(rows[t * kAll.size() + 2].final_error_m, 0.5 * rows[t * kAll.size() + 1].final_error_m) << t;
  for (std::size_t i = 0; i < rows.size(); ++i) {
    const EstimatorKind kind = runs[i].estimator;
    if (kind == EstimatorKind::kRbfnn) continue;  // the paper's: biased on fma-1 (README), not pinned
    EXPECT_TRUE(rows[i].reached) << runs[i].estimator_label << " target " << runs[i].target_index;
    EXPECT_LT(rows[i].settle_s, 6.0) << runs[i].estimator_label << " target " << runs[i].target_index;
    // no steady bias: the mean error of the last second is well inside the band
    EXPECT_LT(rows[i].final_error_m, 0.3e-3) << runs[i].estimator_label << " target " << runs[i].target_index;
  }
}

TEST(Estimators, Fma2SmallGridEveryEstimator) {
  const control::Preset preset = *control::find_preset("fma-2");
  const std::vector<Target> targets = {{0.5, 0.5, 0.5}, {0.6, -0.6, 0.3}};
  const auto runs = runs_for(preset, targets, kAll);
  const auto rows = sweep(preset, 20.0, runs);
  print("fma-2 small grid", runs, rows, targets.size());
  for (std::size_t i = 0; i < rows.size(); ++i) {
    const EstimatorKind kind = runs[i].estimator;
    if (kind == EstimatorKind::kRbfnn) continue;  // per-coordinate networks fail on fma-2 (README)
    EXPECT_TRUE(rows[i].reached) << runs[i].estimator_label << " target " << runs[i].target_index;
    EXPECT_LT(rows[i].settle_s, 12.0) << runs[i].estimator_label << " target " << runs[i].target_index;
    EXPECT_LT(rows[i].final_error_m, 0.3e-3) << runs[i].estimator_label << " target " << runs[i].target_index;
  }
}

// --- issue 11's goal grids (README "Estimators"), printed ----------------------------------------

TEST(Estimators, DISABLED_GoalGrids) {
  {
    const control::Preset preset = *control::find_preset("fma-1");
    std::vector<Target> targets;
    for (double th : {0.3, 0.6, 0.9, 1.2, 1.35})
      for (double ph : {-1.2, -0.8, -0.4, 0.0, 0.4, 0.8, 1.2}) targets.push_back({th, ph, 0.0});
    const auto runs = runs_for(preset, targets, kAll);
    print("fma-1 5x7 (12 s)", runs, sweep(preset, 12.0, runs), targets.size());
  }
  {
    const control::Preset preset = *control::find_preset("fma-2");
    std::vector<Target> targets;
    for (double th1 : {0.2, 0.5, 0.8, 1.1})
      for (double th2 : {0.2, 0.5, 0.8, 1.1}) targets.push_back({th1, 0.5, th2});
    for (double th1 : {0.2, 0.6, 1.0})
      for (double th2 : {-0.6, 0.3, 0.9})
        for (double ph : {-0.6, 0.6}) targets.push_back({th1, ph, th2});
    const auto runs = runs_for(preset, targets, kAll);
    print("fma-2 4x4 + test grid (20 s)", runs, sweep(preset, 20.0, runs), targets.size());
  }
}

}  // namespace
}  // namespace softarm
