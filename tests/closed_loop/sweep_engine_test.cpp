// The sweep engine: rows scored from the true tip, the same on any number of worker threads.
#include <gtest/gtest.h>

#include <cmath>

#include "control/presets.hpp"
#include "server/sweep.hpp"
#include "tests/closed_loop/model_tip.hpp"

namespace softarm {
namespace {

std::vector<server::SweepRun> fma1_runs(const control::Preset& preset) {
  std::vector<server::SweepRun> runs;
  std::size_t index = 0;
  int target_index = 0;
  for (double phi : {-0.4, 0.4}) {
    for (auto kind : {control::EstimatorKind::kIntegral, control::EstimatorKind::kRbfnn}) {
      server::SweepRun run;
      run.index = index++;
      run.target_index = target_index;
      run.target_m = testing::model_tip(preset, 0.6, phi);
      run.estimator = kind;
      run.estimator_label = control::to_string(kind);
      runs.push_back(run);
    }
    ++target_index;
  }
  server::SweepRun far;
  far.index = index++;
  far.target_index = target_index;
  far.target_m = control::Vec3(1.0, 1.0, 1.0);  // a metre away: outside any FMA's reach
  runs.push_back(far);
  return runs;
}

TEST(SweepEngine, ScoresRunsAndIsTheSameOnOneOrTwoThreads) {
  server::SweepSettings settings;
  settings.preset = *control::find_preset("fma-1");
  settings.duration_s = 8.0;
  const auto runs = fma1_runs(settings.preset);
  std::size_t last_done = 0;
  const auto one = server::run_sweep(settings, runs, 1, [&](std::size_t done, std::size_t total) {
    EXPECT_EQ(done, last_done + 1);
    EXPECT_EQ(total, runs.size());
    last_done = done;
  });
  const auto two = server::run_sweep(settings, runs, 2);
  ASSERT_EQ(one.size(), runs.size());
  ASSERT_EQ(last_done, runs.size());
  // The integral observer reaches both targets within 1 mm in 8 s (README workspace map: < 1 s).
  for (int i : {0, 2}) {
    EXPECT_TRUE(one[i].reached) << i;
    EXPECT_LT(one[i].settle_s, 4.0) << i;
    EXPECT_LT(one[i].final_error_m, 0.5e-3) << i;
    EXPECT_GT(one[i].iae_m_s, 0.0);
    EXPECT_GT(one[i].effort_u2_s, 0.0);
    EXPECT_GE(one[i].overshoot_pct, 0.0);
  }
  EXPECT_EQ(one.back().failure, server::SweepFailure::kUnreachable);
  EXPECT_NE(one.back().detail.find("outside the reachable workspace"), std::string::npos);
  for (std::size_t i = 0; i < runs.size(); ++i) {
    EXPECT_EQ(one[i].failure, two[i].failure) << i;
    EXPECT_EQ(one[i].reached, two[i].reached) << i;
    if (one[i].failure == server::SweepFailure::kUnreachable) continue;
    EXPECT_EQ(one[i].final_error_m, two[i].final_error_m) << i;  // bit for bit: each run owns its plant
    EXPECT_EQ(one[i].iae_m_s, two[i].iae_m_s) << i;
  }
}

TEST(SweepEngine, CancelLeavesTheRestMarked) {
  server::SweepSettings settings;
  settings.preset = *control::find_preset("fma-1");
  settings.duration_s = 2.0;
  const auto runs = fma1_runs(settings.preset);
  std::atomic<bool> cancel{false};
  const auto rows = server::run_sweep(
      settings, runs, 1, [&](std::size_t, std::size_t) { cancel = true; }, &cancel);
  EXPECT_NE(rows[0].failure, server::SweepFailure::kFault);
  for (std::size_t i = 1; i < rows.size(); ++i) {
    EXPECT_EQ(rows[i].failure, server::SweepFailure::kFault) << i;
    EXPECT_EQ(rows[i].detail, "cancelled") << i;
  }
}

}  // namespace
}  // namespace softarm
