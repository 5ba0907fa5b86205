// Scenario paper-fig3 (SPEC §3): paper-sim from rest to x* = 0.5, a lateral tip force F = 0.01
// along +x from t = 75 s, 150 s, once with each estimator, with anti-windup off (the paper's
// observer (12) as written, paper-sim's default) and on (ours: clamp and conditional
// integration). Each is pinned to its own figures, the README's table (bands around the
// measured values; the run is deterministic, ideal sensing).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <optional>

#include "control/presets.hpp"
#include "server/simulation.hpp"

namespace softarm {
namespace {

constexpr double kTarget_m = 0.5;
constexpr double kBand_m = 0.005 * kTarget_m;  // 0.5 % of x*
constexpr double kThetaLimit_rad = 1.45;       // paper-sim's theta limit

struct Fig3 {
  double entered_before_force_s = NAN;   // x stays within the band from here until 75 s
  double entered_after_force_s = NAN;    // x stays within the band from here until 150 s
  double left_band_after_force = false;  // the force pushed x out of the band
  double x_at_10_s = NAN;
  double max_dev_after_force_m = 0.0;
  double x_end = NAN;
  double theta_hat_max_rad = -INFINITY;
  double beyond_limit_s = 0.0;   // theta_hat above the theta limit, in total
  double at_limit_from_s = NAN;  // theta_hat first and last at (or above) the limit
  double at_limit_until_s = NAN;
  control::RunMetrics metrics;
};

// anti_windup: unset = the preset's default.
Fig3 run_fig3(control::EstimatorKind estimator, const char* rbfnn_set, std::optional<bool> anti_windup) {
  control::Preset preset = *control::find_preset("paper-sim");
  if (anti_windup) preset.anti_windup = *anti_windup;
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
    const double theta_hat = s.fma[0].theta_hat_rad;
    out.theta_hat_max_rad = std::max(out.theta_hat_max_rad, theta_hat);
    if (theta_hat > kThetaLimit_rad + 1e-12) out.beyond_limit_s += run.period_s();
    if (theta_hat >= kThetaLimit_rad - 1e-12) {
      if (std::isnan(out.at_limit_from_s)) out.at_limit_from_s = s.t_s;
      out.at_limit_until_s = s.t_s;
    }
  }
  out.x_end = s.tip_m.x();
  if (last_out_before < 74.999) out.entered_before_force_s = last_out_before;
  if (in_band) out.entered_after_force_s = last_out_after;
  out.metrics = run.metrics();
  return out;
}

void expect_settles_and_recovers(const Fig3& r) {
  EXPECT_LT(r.entered_before_force_s, 75.0) << "x not within 0.5 % of x* before the force";
  EXPECT_LT(r.entered_after_force_s, 150.0) << "x not back within 0.5 % by 150 s";
  EXPECT_NEAR(r.x_end, kTarget_m, kBand_m);
  // The force does push the tip (by ~2 mm, inside the 0.5 % band: F L / k is small on this arm).
  EXPECT_GT(r.max_dev_after_force_m, 1e-3);
  // Integral action: no steady-state error once the force is compensated.
  EXPECT_LT(r.metrics.axis[0].final_error_m, 1e-4);
}

// The paper's law: (12) integrates freely while the arm rises, theta_hat winds far past the
// 1.45 rad limit (to ~3.5 rad at 2.2 s) and the tip overshoots by ~53 %; it still settles.
// Measured: overshoot 53.4 %, rise 1.29 s, settling 39.6 s, IAE 3.36 m s, theta_hat above the
// limit for 6.4 s (0.59 s to 12.5 s), 1.9 mm after the force.
TEST(PaperFig3, IntegralObserverAsWrittenOvershootsByHalfAndSettles) {
  const Fig3 r = run_fig3(control::EstimatorKind::kIntegral, "default", false);
  expect_settles_and_recovers(r);
  const control::AxisMetrics& x = r.metrics.axis[0];
  EXPECT_NEAR(x.overshoot_pct, 53.4, 3.0);
  EXPECT_NEAR(x.rise_time_s, 1.29, 0.1);
  EXPECT_NEAR(x.settling_time_s, 39.6, 2.0);
  EXPECT_NEAR(x.iae_m_s, 3.36, 0.15);
  EXPECT_GT(r.theta_hat_max_rad, 3.0) << "no wind-up past the theta limit";
  EXPECT_NEAR(r.beyond_limit_s, 6.4, 0.5);
  EXPECT_NEAR(r.max_dev_after_force_m, 1.86e-3, 0.2e-3);
}

// Ours (the FMA presets' default): theta_hat held at its 1.45 rad limit from 0.59 s to 4.45 s,
// never beyond; overshoot 15.0 %, rise 3.02 s, settling 28.2 s, IAE 1.68 m s, 2.1 mm after the
// force.
TEST(PaperFig3, IntegralObserverWithAntiWindupSitsAtTheLimitAndOvershootsLess) {
  const Fig3 r = run_fig3(control::EstimatorKind::kIntegral, "default", true);
  expect_settles_and_recovers(r);
  const control::AxisMetrics& x = r.metrics.axis[0];
  EXPECT_NEAR(x.overshoot_pct, 15.0, 1.5);
  EXPECT_NEAR(x.rise_time_s, 3.02, 0.1);
  EXPECT_NEAR(x.settling_time_s, 28.2, 1.5);
  EXPECT_NEAR(x.iae_m_s, 1.68, 0.1);
  EXPECT_LE(r.theta_hat_max_rad, kThetaLimit_rad + 1e-12) << "theta_hat beyond its limit";
  EXPECT_EQ(r.beyond_limit_s, 0.0);
  EXPECT_NEAR(r.at_limit_from_s, 0.59, 0.05);
  EXPECT_NEAR(r.at_limit_until_s, 4.45, 0.1);
  EXPECT_NEAR(r.max_dev_after_force_m, 2.13e-3, 0.2e-3);
}

// paper-sim runs the paper's law unless told otherwise: the default is the run without
// anti-windup, sample for sample (same metrics).
TEST(PaperFig3, PresetDefaultIsAntiWindupOff) {
  const Fig3 by_default = run_fig3(control::EstimatorKind::kIntegral, "default", std::nullopt);
  const Fig3 off = run_fig3(control::EstimatorKind::kIntegral, "default", false);
  EXPECT_EQ(by_default.metrics.axis[0].overshoot_pct, off.metrics.axis[0].overshoot_pct);
  EXPECT_EQ(by_default.metrics.axis[0].iae_m_s, off.metrics.axis[0].iae_m_s);
  EXPECT_EQ(by_default.theta_hat_max_rad, off.theta_hat_max_rad);
}

// Before its first fit (2000 pairs, 2 s) the RBFNN leans on (12), so anti-windup changes its
// start too: off 12.5 % overshoot, settling 4.2 s, IAE 0.78 m s; on 3.0 %, 5.2 s, 1.05 m s. Either
// way it settles faster than the integral observer of the same setting, as the paper reports.
TEST(PaperFig3, DefaultRbfnnSettlesFasterThanTheIntegralObserver) {
  for (const bool anti_windup : {false, true}) {
    SCOPED_TRACE(anti_windup ? "anti-windup on" : "anti-windup off");
    const Fig3 rbfnn = run_fig3(control::EstimatorKind::kRbfnn, "default", anti_windup);
    const Fig3 integral = run_fig3(control::EstimatorKind::kIntegral, "default", anti_windup);
    EXPECT_LT(rbfnn.entered_before_force_s, 75.0);
    EXPECT_LT(rbfnn.entered_after_force_s, 150.0);
    EXPECT_NEAR(rbfnn.x_end, kTarget_m, kBand_m);
    EXPECT_LT(rbfnn.metrics.axis[0].settling_time_s, integral.metrics.axis[0].settling_time_s);
    EXPECT_LT(rbfnn.metrics.axis[0].iae_m_s, integral.metrics.axis[0].iae_m_s);
    const control::AxisMetrics& x = rbfnn.metrics.axis[0];
    EXPECT_NEAR(x.overshoot_pct, anti_windup ? 3.0 : 12.5, anti_windup ? 0.5 : 1.5);
    EXPECT_NEAR(x.settling_time_s, anti_windup ? 5.2 : 4.2, 0.5);
    EXPECT_NEAR(x.iae_m_s, anti_windup ? 1.05 : 0.78, 0.08);
    if (anti_windup)
      EXPECT_LE(rbfnn.theta_hat_max_rad, kThetaLimit_rad + 1e-12);
    else
      EXPECT_GT(rbfnn.theta_hat_max_rad, kThetaLimit_rad);
  }
}

// Issue 11's goal on paper-fig3, as measured (README "Estimators"): both learned estimators with
// residual integral action settle and recover from the force with no steady error, where the
// paper-set RBFNN never settles; rbfnn-residual settles 3-5x sooner than (12) of the same
// setting (7.6 s off, 10.2 s on) but later than the plain default RBFNN (4.2 s / 5.2 s): the goal
// "beats the default set's 5.2 s / 3.0 %" is missed. rbfnn-joint's model prior gives theta_hat
// = 0.81 rad at once, and this arm's weak kp (0.2 against k = 5) alone takes 6 s to rise: 29 s.
TEST(PaperFig3, ResidualAndJointRbfnnSettleWhereThePaperSetDoesNot) {
  for (const bool anti_windup : {false, true}) {
    SCOPED_TRACE(anti_windup ? "anti-windup on" : "anti-windup off");
    const Fig3 integral = run_fig3(control::EstimatorKind::kIntegral, "default", anti_windup);
    for (const auto kind : {control::EstimatorKind::kRbfnnResidual, control::EstimatorKind::kRbfnnJoint}) {
      SCOPED_TRACE(control::to_string(kind));
      const Fig3 learned = run_fig3(kind, "default", anti_windup);
      expect_settles_and_recovers(learned);
      const control::AxisMetrics& x = learned.metrics.axis[0];
      std::printf(
          "%s anti-windup %s: overshoot %.1f %%, rise %.2f s, settling %.2f s, IAE %.3f m s, "
          "after the force %.2f mm\n",
          control::to_string(kind), anti_windup ? "on" : "off", x.overshoot_pct, x.rise_time_s, x.settling_time_s,
          x.iae_m_s, 1e3 * learned.max_dev_after_force_m);
      if (kind == control::EstimatorKind::kRbfnnResidual) {
        EXPECT_LT(x.settling_time_s, 0.5 * integral.metrics.axis[0].settling_time_s);
        EXPECT_NEAR(x.settling_time_s, anti_windup ? 10.2 : 7.6, 1.0);
        EXPECT_NEAR(x.overshoot_pct, anti_windup ? 5.3 : 22.3, 1.5);
      } else {
        EXPECT_NEAR(x.settling_time_s, 29.1, 2.0);
        EXPECT_NEAR(x.overshoot_pct, 15.4, 1.5);
      }
    }
  }
}

TEST(PaperFig3, PaperRbfnnParameterSetDriftsAway) {
  // Read literally (c = 0, rho = 1, m = 2 on x in metres), both neurons are exp(-x^2/2): the
  // fit has one effective weight w and theta_hat = w exp(-x*^2/2). Each refit on pairs where the
  // arm lags below x* lowers w (exp(-x^2/2) falls while theta rises with x), so the estimate
  // creeps down: with anti-windup the arm gets near x* while the integral observer fills the
  // first batch, then drifts away and never settles. This test states that behaviour.
  const Fig3 r = run_fig3(control::EstimatorKind::kRbfnn, "paper", true);
  EXPECT_NEAR(r.x_at_10_s, kTarget_m, 0.05 * kTarget_m) << "near x* after the first fit";
  EXPECT_GT(std::abs(r.x_end - kTarget_m), 0.2 * kTarget_m) << "drifted far from x* by 150 s";
  EXPECT_LT(r.x_end, r.x_at_10_s) << "the drift is downwards";
  EXPECT_TRUE(std::isnan(r.metrics.axis[0].settling_time_s));
}

TEST(PaperFig3, PaperRbfnnParameterSetWithoutAntiWindupFoldsOver) {
  // Without the clamp, the first batch is gathered by (12) as written (theta_hat ~3.5 rad), and
  // the fit's unclamped predictions keep theta_hat past the limit for the rest of the run: the
  // tip is at 0.75 m at 10 s and never settles.
  const Fig3 r = run_fig3(control::EstimatorKind::kRbfnn, "paper", false);
  EXPECT_GT(r.beyond_limit_s, 100.0);
  EXPECT_GT(r.x_at_10_s, 0.7);
  EXPECT_TRUE(std::isnan(r.metrics.axis[0].settling_time_s));
}

}  // namespace
}  // namespace softarm
