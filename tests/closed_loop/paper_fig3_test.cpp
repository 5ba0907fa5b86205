// Scenario paper-fig3 (SPEC §3): paper-sim from rest to x* = 0.5, a lateral tip force F = 0.01
// along +x from t = 75 s, 150 s, once with each estimator.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>

#include "control/presets.hpp"
#include "server/simulation.hpp"

namespace softarm {
namespace {

constexpr double kTarget_m = 0.5;
constexpr double kBand_m = 0.005 * kTarget_m;  // 0.5 % of x*

struct Fig3 {
  double entered_before_force_s = NAN;  // x stays within the band from here until 75 s
  double entered_after_force_s = NAN;   // x stays within the band from here until 150 s
  double left_band_after_force = false; // the force pushed x out of the band
  double x_at_10_s = NAN;
  double max_dev_after_force_m = 0.0;
  double x_end = NAN;
  control::RunMetrics metrics;
};

Fig3 run_fig3(control::EstimatorKind estimator, const char* rbfnn_set) {
  const control::Preset preset = *control::find_preset("paper-sim");
  server::RunSpec spec;
  spec.preset = preset;
  spec.estimator = estimator;
  spec.rbfnn = std::string(rbfnn_set) == "paper" ? preset.rbfnn_paper : preset.rbfnn_default;
  spec.target_m = control::Vec3(kTarget_m, 0.0, 0.0);
  spec.duration_s = 150.0;
  spec.force = server::ForceEvent{75.0, control::Vec3(0.01, 0.0, 0.0)};
  server::SimulatedRun run(spec);
  control::Sample s;
  Fig3 out;
  double last_out_before = 0.0, last_out_after = 75.0;
  bool in_band = false;
  while (!run.done()) {
    run.step(s);
    const double x = s.tip_m.x();  // ideal sensing: measured = true
    in_band = std::abs(x - kTarget_m) <= kBand_m;
    if (s.t_s < 75.0 && !in_band) last_out_before = s.t_s;
    if (s.t_s >= 75.0) out.max_dev_after_force_m = std::max(out.max_dev_after_force_m, std::abs(x - kTarget_m));
    if (s.t_s >= 75.0 && !in_band) {
      last_out_after = s.t_s;
      out.left_band_after_force = true;
    }
    if (s.seq == 10000) out.x_at_10_s = x;
  }
  out.x_end = s.tip_m.x();
  if (last_out_before < 74.999) out.entered_before_force_s = last_out_before;
  if (in_band) out.entered_after_force_s = last_out_after;
  out.metrics = run.metrics();
  return out;
}

TEST(PaperFig3, IntegralObserverSettlesBeforeTheForceAndRecovers) {
  const Fig3 r = run_fig3(control::EstimatorKind::kIntegral, "default");
  EXPECT_LT(r.entered_before_force_s, 75.0) << "x not within 0.5 % of x* before the force";
  EXPECT_LT(r.entered_after_force_s, 150.0) << "x not back within 0.5 % by 150 s";
  EXPECT_NEAR(r.x_end, kTarget_m, kBand_m);
  // The force does push the tip (by ~2 mm, inside the 0.5 % band: F L / k is small on this arm).
  EXPECT_GT(r.max_dev_after_force_m, 1e-3);
  // Integral action: no steady-state error once the force is compensated.
  EXPECT_LT(r.metrics.axis[0].final_error_m, 1e-4);
}

TEST(PaperFig3, DefaultRbfnnSettlesFasterThanTheIntegralObserver) {
  const Fig3 rbfnn = run_fig3(control::EstimatorKind::kRbfnn, "default");
  const Fig3 integral = run_fig3(control::EstimatorKind::kIntegral, "default");
  EXPECT_LT(rbfnn.entered_before_force_s, 75.0);
  EXPECT_LT(rbfnn.entered_after_force_s, 150.0);
  EXPECT_NEAR(rbfnn.x_end, kTarget_m, kBand_m);
  // The paper: "the RBFNN estimator can lead to a faster response"; the integral observer is
  // slower (here also with more overshoot, the paper's "larger kI ... increases the overshoot").
  EXPECT_LT(rbfnn.metrics.axis[0].settling_time_s, integral.metrics.axis[0].settling_time_s);
  EXPECT_LT(rbfnn.metrics.axis[0].iae_m_s, integral.metrics.axis[0].iae_m_s);
}

TEST(PaperFig3, PaperRbfnnParameterSetDriftsAway) {
  // Read literally (c = 0, rho = 1, m = 2 on x in metres), both neurons are exp(-x^2/2): the
  // fit has one effective weight w and theta_hat = w exp(-x*^2/2). Each refit on pairs where the
  // arm lags below x* lowers w (exp(-x^2/2) falls while theta rises with x), so the estimate
  // creeps down: the arm gets near x* while the integral observer fills the first batch, then
  // drifts away and never settles. This test states that behaviour.
  const Fig3 r = run_fig3(control::EstimatorKind::kRbfnn, "paper");
  EXPECT_NEAR(r.x_at_10_s, kTarget_m, 0.05 * kTarget_m) << "near x* after the first fit";
  EXPECT_GT(std::abs(r.x_end - kTarget_m), 0.2 * kTarget_m) << "drifted far from x* by 150 s";
  EXPECT_LT(r.x_end, r.x_at_10_s) << "the drift is downwards";
  EXPECT_TRUE(std::isnan(r.metrics.axis[0].settling_time_s));
}

}  // namespace
}  // namespace softarm
