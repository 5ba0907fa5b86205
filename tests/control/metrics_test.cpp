// Run metrics on synthetic responses whose metrics are known in closed form.
#include "control/metrics.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <numbers>

#include "control/presets.hpp"
#include "tests/allocation_counter.hpp"

namespace softarm::control {
namespace {

constexpr double kPi = std::numbers::pi;

// Feeds x(t) on axis x (y held at its target, z unregulated and wandering), sampled every dt
// from t0 (exclusive) to t1 (inclusive), with a constant effort of 2.
void feed(MetricsAccumulator& m, double t0, double t1, double dt, double target_x,
          const std::function<double(double)>& x) {
  const long steps = std::lround((t1 - t0) / dt);
  for (long k = 1; k <= steps; ++k) {
    const double t = t0 + static_cast<double>(k) * dt;
    m.add(t, dt, Vec3(x(t), 0.2, std::sin(t)), Vec3(target_x, 0.2, 0.0), 2.0);
  }
}

TEST(Metrics, FirstOrderStep) {
  // x = A (1 - exp(-t/tau)): progress 1 - exp(-t/tau) hits 10 % at tau ln(10/9) and 90 % at
  // tau ln 10, so rise = tau ln 9. With A = 0.1 m the band is max(2 % of 0.1, 0.5 mm) = 2 mm, and
  // |e| = A exp(-t/tau) <= 0.02 A from t = tau ln 50. No overshoot. IAE = A tau (1 - e^(-T/tau)),
  // RMSE^2 = (1/T) int A^2 exp(-2t/tau) dt = A^2 tau / (2T) (1 - e^(-2T/tau)).
  constexpr double kTau = 0.5;
  constexpr double kA = 0.1;
  constexpr double kT = 5.0;
  constexpr double kDt = 1e-3;
  MetricsAccumulator m({true, true, false});
  m.start(0.0, Vec3(0.0, 0.2, 0.0), Vec3(kA, 0.2, 0.0));
  feed(m, 0.0, kT, kDt, kA, [&](double t) { return kA * (1.0 - std::exp(-t / kTau)); });
  const RunMetrics r = m.result();
  const AxisMetrics& x = r.axis[0];
  EXPECT_TRUE(x.regulated);
  EXPECT_NEAR(x.rise_time_s, kTau * std::log(9.0), 1e-6);
  EXPECT_NEAR(x.settling_time_s, kTau * std::log(50.0), 1e-6);
  EXPECT_EQ(x.overshoot_pct, 0.0);
  EXPECT_NEAR(x.final_error_m, kA * std::exp(-kT / kTau), 1e-12);
  // Right Riemann sums: off by ~ dt/2 * (e(0) - e(T)).
  EXPECT_NEAR(x.iae_m_s, kA * kTau * (1.0 - std::exp(-kT / kTau)), kA * kDt);
  EXPECT_NEAR(x.rmse_m, kA * std::sqrt(kTau / (2.0 * kT)), 1e-3 * kA);
  EXPECT_EQ(r.samples, 5000);
  EXPECT_NEAR(r.effort_u2_s, 2.0 * kT, 1e-9);

  // y was regulated but never moved: no step, so no overshoot or rise time; settled from the start.
  const AxisMetrics& y = r.axis[1];
  EXPECT_TRUE(std::isnan(y.overshoot_pct));
  EXPECT_TRUE(std::isnan(y.rise_time_s));
  EXPECT_EQ(y.settling_time_s, 0.0);
  EXPECT_EQ(y.final_error_m, 0.0);
  EXPECT_EQ(y.rmse_m, 0.0);

  // z is not regulated: everything null.
  const AxisMetrics& z = r.axis[2];
  EXPECT_FALSE(z.regulated);
  for (double v : {z.final_error_m, z.overshoot_pct, z.rise_time_s, z.settling_time_s, z.rmse_m, z.iae_m_s})
    EXPECT_TRUE(std::isnan(v));
}

// Unit step response of a second-order system with damping zeta < 1 and natural frequency wn.
double second_order(double t, double zeta, double wn) {
  const double root = std::sqrt(1.0 - zeta * zeta);
  return 1.0 - std::exp(-zeta * wn * t) / root * std::sin(wn * root * t + std::acos(zeta));
}

TEST(Metrics, UnderdampedSecondOrderOvershoot) {
  // Peak overshoot of the unit step: exp(-zeta pi / sqrt(1 - zeta^2)); zeta = 0.3 -> 37.23 %.
  // Settling happens before the envelope exp(-zeta wn t)/sqrt(1 - zeta^2) drops to 2 %, and
  // after the envelope's time minus half a damped period (the error peaks every half period).
  constexpr double kZeta = 0.3;
  const double wn = 2.0 * kPi;
  constexpr double kA = 0.05;  // band = max(1 mm, 0.5 mm) = 2 % of the step
  MetricsAccumulator m({true, true, true});
  m.start(0.0, Vec3(0.0, 0.2, 0.0), Vec3(kA, 0.2, 0.0));
  for (long k = 1; k <= 100000; ++k) {  // 10 s at 0.1 ms
    const double t = static_cast<double>(k) * 1e-4;
    m.add(t, 1e-4, Vec3(kA * second_order(t, kZeta, wn), 0.2, 0.0), Vec3(kA, 0.2, 0.0), 0.0);
  }
  const AxisMetrics x = m.result().axis[0];
  const double root = std::sqrt(1.0 - kZeta * kZeta);
  EXPECT_NEAR(x.overshoot_pct, 100.0 * std::exp(-kZeta * kPi / root), 1e-4);
  const double envelope_s = std::log(50.0 / root) / (kZeta * wn);
  const double half_period_s = kPi / (wn * root);
  EXPECT_LE(x.settling_time_s, envelope_s);
  EXPECT_GE(x.settling_time_s, envelope_s - half_period_s);
  EXPECT_GT(x.rise_time_s, 0.0);
  EXPECT_LT(x.rise_time_s, half_period_s);  // 90 % is reached before the first peak
}

TEST(Metrics, DownwardStepOvershootsBelow) {
  // Mirror image: from 0.05 to 0 m the excursion below 0 is the overshoot.
  constexpr double kZeta = 0.5;
  const double wn = 2.0 * kPi;
  constexpr double kA = 0.05;
  MetricsAccumulator m({true, false, false});
  m.start(0.0, Vec3(kA, 0.0, 0.0), Vec3(0.0, 0.0, 0.0));
  for (long k = 1; k <= 50000; ++k) {
    const double t = static_cast<double>(k) * 1e-4;
    m.add(t, 1e-4, Vec3(kA * (1.0 - second_order(t, kZeta, wn)), 0.0, 0.0), Vec3::Zero(), 0.0);
  }
  EXPECT_NEAR(m.result().axis[0].overshoot_pct, 100.0 * std::exp(-kZeta * kPi / std::sqrt(1.0 - kZeta * kZeta)), 1e-4);
}

TEST(Metrics, TargetChangeStartsANewStep) {
  // First step 0 -> 0.1 for 5 s (tau = 0.5), then the target moves to 0.2 at t = 5: the step
  // metrics restart there from x(5) = 0.1 (1 - e^-10), so rise = tau ln 9 and settling ~ tau ln 50
  // again, measured from t = 5.
  constexpr double kTau = 0.5;
  MetricsAccumulator m({true, false, false});
  m.start(0.0, Vec3::Zero(), Vec3(0.1, 0.0, 0.0));
  feed(m, 0.0, 5.0, 1e-3, 0.1, [&](double t) { return 0.1 * (1.0 - std::exp(-t / kTau)); });
  const double x5 = 0.1 * (1.0 - std::exp(-5.0 / kTau));
  // The sample at t = 5 + dt carries the new target; the response starts from there.
  const double t0 = 5.0 + 1e-3;
  m.add(t0, 1e-3, Vec3(x5, 0.0, 0.0), Vec3(0.2, 0.0, 0.0), 0.0);
  feed(m, t0, t0 + 5.0, 1e-3, 0.2, [&](double t) { return x5 + (0.2 - x5) * (1.0 - std::exp(-(t - t0) / kTau)); });
  const AxisMetrics x = m.result().axis[0];
  EXPECT_NEAR(x.rise_time_s, kTau * std::log(9.0), 1e-6);
  EXPECT_NEAR(x.settling_time_s, kTau * std::log(50.0), 1e-6);
  EXPECT_EQ(x.overshoot_pct, 0.0);
  EXPECT_EQ(m.result().samples, 10001);
}

TEST(Metrics, UnfinishedStepHasNoRiseOrSettlingTime) {
  // tau = 1, 1 s: progress 1 - e^-1 = 63 %: 10 % reached, 90 % not; still outside the band.
  MetricsAccumulator m({true, false, false});
  m.start(0.0, Vec3::Zero(), Vec3(0.1, 0.0, 0.0));
  feed(m, 0.0, 1.0, 1e-3, 0.1, [](double t) { return 0.1 * (1.0 - std::exp(-t)); });
  const AxisMetrics x = m.result().axis[0];
  EXPECT_TRUE(std::isnan(x.rise_time_s));
  EXPECT_TRUE(std::isnan(x.settling_time_s));
  EXPECT_NEAR(x.final_error_m, 0.1 * std::exp(-1.0), 1e-12);
}

TEST(Metrics, LeavingTheBandUnsettles) {
  // Settled at once (no step, error 0), then a 1 mm excursion at t = 2 s: settling is the time
  // the error re-enters the 0.5 mm band after it.
  MetricsAccumulator m({true, false, false});
  m.start(0.0, Vec3::Zero(), Vec3::Zero());
  feed(m, 0.0, 2.0, 1e-3, 0.0, [](double) { return 0.0; });
  EXPECT_EQ(m.result().axis[0].settling_time_s, 0.0);
  feed(m, 2.0, 3.0, 1e-3, 0.0, [](double t) { return 1e-3 * std::exp(-(t - 2.0)); });
  // |e| = 1 mm exp(-(t - 2)) <= 0.5 mm from t = 2 + ln 2.
  EXPECT_NEAR(m.result().axis[0].settling_time_s, 2.0 + std::log(2.0), 1e-6);
  feed(m, 3.0, 4.0, 1e-3, 0.0, [](double) { return 0.6e-3; });
  EXPECT_TRUE(std::isnan(m.result().axis[0].settling_time_s));
}

TEST(Metrics, NoSamplesGiveNulls) {
  MetricsAccumulator m({true, true, true});
  m.start(0.0, Vec3::Zero(), Vec3(0.1, 0.0, 0.0));
  const RunMetrics r = m.result();
  EXPECT_EQ(r.samples, 0);
  EXPECT_TRUE(std::isnan(r.axis[0].final_error_m));
  EXPECT_TRUE(std::isnan(r.axis[0].rmse_m));
}

TEST(Metrics, RegulatedAxesOfPresets) {
  EXPECT_EQ(regulated_axes(*find_preset("paper-sim")), (std::array<bool, 3>{true, false, false}));
  EXPECT_EQ(regulated_axes(*find_preset("fma-1")), (std::array<bool, 3>{true, false, true}));
  EXPECT_EQ(regulated_axes(*find_preset("fma-2")), (std::array<bool, 3>{true, true, true}));
}

// --- tracking ----------------------------------------------------------------------------------

// Target x = A sin(w t) (z = A cos(w t) too, y fixed); the tip follows d seconds behind. The
// error tip - target = A (sin(w (t - d)) - sin(w t)) = -2 A sin(w d / 2) cos(w t - w d / 2): RMS
// sqrt(2) A sin(w d / 2), largest 2 A sin(w d / 2), and the lag is d.
TEST(Tracking, DelayedSineGivesItsLagRmsAndMax) {
  const double a = 0.003;
  const double period = 10.0;
  const double w = 2 * kPi / period;
  const double dt = 0.001;
  for (double d : {0.0, 0.05, 0.3137, 1.2}) {
    TrackingAccumulator t;
    t.start({true, false, true}, {true, false, true}, dt, period, period);
    for (int k = 0; k < 30000; ++k) {
      const double time = k * dt;
      const Vec3 target(a * std::sin(w * time), 0.02, a * std::cos(w * time));
      const double late = std::max(time - d, 0.0);
      const Vec3 tip(a * std::sin(w * late), 0.0, a * std::cos(w * late));
      t.add(time, tip, target);
    }
    const TrackingMetrics m = t.result();
    ASSERT_TRUE(m.active);
    EXPECT_EQ(m.samples, 20000);  // after the first period
    EXPECT_NEAR(m.max_lag_s, 5.0, 1e-9);
    const double amplitude = 2 * a * std::sin(w * d / 2);
    for (int k : {0, 2}) {
      EXPECT_NEAR(m.axis[k].rms_m, amplitude / std::sqrt(2.0), 1e-3 * a) << "d " << d << " axis " << k;
      EXPECT_NEAR(m.axis[k].max_m, amplitude, 1e-3 * a) << "d " << d;
      EXPECT_NEAR(m.axis[k].lag_s, d, 2e-3) << "axis " << k;  // grid of 25 ms, refined
    }
    EXPECT_TRUE(std::isnan(m.axis[1].rms_m));  // not regulated
    EXPECT_TRUE(std::isnan(m.axis[1].lag_s));
  }
}

TEST(Tracking, AxisThatDoesNotMoveHasNoLagAndNothingBeforeTheWindow) {
  TrackingAccumulator t;
  EXPECT_FALSE(t.result().active);
  t.start({true, false, true}, {true, false, false}, 0.001, 2.0, 2.0);
  for (int k = 0; k < 1000; ++k) t.add(k * 0.001, Vec3(0, 0, 0.001), Vec3(0, 0, 0));
  EXPECT_FALSE(t.result().active);  // still in the first period
  for (int k = 1000; k < 3000; ++k) t.add(k * 0.001, Vec3(0, 0, 0.001), Vec3(0, 0, 0));
  const TrackingMetrics m = t.result();
  ASSERT_TRUE(m.active);
  EXPECT_EQ(m.samples, 1000);
  EXPECT_NEAR(m.axis[2].rms_m, 0.001, 1e-15);
  EXPECT_NEAR(m.axis[2].max_m, 0.001, 1e-15);
  EXPECT_TRUE(std::isnan(m.axis[2].lag_s));
  t.stop();
  t.add(4.0, Vec3(1, 1, 1), Vec3::Zero());  // ignored once stopped
  EXPECT_EQ(t.result().samples, 1000);
}

TEST(Tracking, StartAndAddAllocateNothing) {
  TrackingAccumulator t;
  const long before = softarm::testing::t_allocations;
  t.start({true, true, true}, {true, true, true}, 0.001, 0.0, 100.0);  // lags up to 8.191 s
  for (int k = 0; k < 20000; ++k) t.add(k * 0.001, Vec3::Zero(), Vec3::Constant(std::sin(k * 1e-3)));
  const TrackingMetrics m = t.result();
  EXPECT_EQ(softarm::testing::t_allocations, before);
  EXPECT_NEAR(m.max_lag_s, 8.191, 0.05);
}

}  // namespace
}  // namespace softarm::control
