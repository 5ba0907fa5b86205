// control::Regulator on synthetic measurements: the arm is held (or swept) at chosen joint
// variables, the tip poses come from the model's kinematics, and every expected value is derived
// by hand from eq. (11), (12), (15) and the anti-windup rules of SPEC §4.
#include "control/regulator.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <memory>
#include <numbers>

#include "control/kinematics.hpp"
#include "control/presets.hpp"
#include "control/pressure.hpp"
#include "control/workspace.hpp"
#include "tests/allocation_counter.hpp"

namespace softarm::control {
namespace {

constexpr double kDt = 0.001;

// An ideal tracker frame of the model arm at q, taken at t_s.
Measurement measure(const Preset& preset, const JointVars& q, double t_s, bool fresh = true) {
  Measurement m;
  m.t_s = t_s;
  m.period_s = kDt;
  m.fresh = fresh;
  m.frame_age_s = 0.0;
  m.fmas = preset.fmas;
  tip_poses(chain_model(preset), q, m.tip);
  return m;
}

JointVars joints(double theta1, double phi1 = 0.0, double theta2 = 0.0, double phi2 = 0.0) {
  JointVars q;
  q.theta_rad = {theta1, theta2};
  q.phi_rad = {phi1, phi2};
  return q;
}

// Paper-sim tip x of a unit-length, 3-link planar arm bent by theta (written out, not taken
// from kinematics.cpp): link i points at angle i theta/3 from +y, so x = (1/3) sum sin(i theta/3).
double paper_x(double theta) { return (std::sin(theta / 3.0) + std::sin(2.0 * theta / 3.0) + std::sin(theta)) / 3.0; }

// theta with paper_x(theta) = x on [0, pi/2] (x is increasing there), by bisection.
double paper_inverse(double x) {
  double lo = 0.0;
  double hi = std::numbers::pi / 2.0;
  for (int i = 0; i < 200; ++i) {
    const double mid = 0.5 * (lo + hi);
    (paper_x(mid) < x ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

double observer_length(const Preset& p) {
  return p.observer_length_m > 0.0 ? p.observer_length_m : p.model.length_m * p.fmas;
}

// Angle difference wrapped to [-pi, pi].
double angle_diff(double a, double b) { return std::remainder(a - b, 2.0 * std::numbers::pi); }

// Drives a regulator with the arm held at q; the clock advances one period per tick.
struct Bench {
  Preset preset;
  Regulator reg;
  JointVars q;
  double t_s = 0.0;
  Command cmd{};

  Bench(const Preset& p, const JointVars& q0) : preset(p), reg(p), q(q0) { reg.reset(measure(p, q, t_s)); }
  const Command& tick() {
    t_s += kDt;
    reg.update(measure(preset, q, t_s), cmd);
    return cmd;
  }
  const FmaEstimate& est(int j = 0) const { return reg.estimates()[j]; }
};

// --- paper-sim: eq. (12) and (15) by hand -------------------------------------------------------

TEST(Regulator, PaperSimFirstTickFromRestIsEquations12And15) {
  const Preset p = *find_preset("paper-sim");
  Bench b(p, joints(0.0));
  ASSERT_EQ(b.est().theta_hat_rad, 0.0);
  ASSERT_EQ(b.est().delta_hat, 0.0);  // -k theta / n at theta = 0
  b.reg.set_target(Vec3(0.5, 1.0, 0.0));
  const Command& cmd = b.tick();

  // L = observer length: paper-sim leaves observer_length_m at 0, so the model's 1 m.
  const double length = observer_length(p);
  ASSERT_EQ(length, 1.0);
  // (12): theta_hat = 0 + kI (x* - x) / L dt = 5 * (0.5 - 0) / 1 * 0.001 = 0.0025
  const double theta_hat = p.gains.ki * (0.5 - 0.0) / length * kDt;
  EXPECT_NEAR(theta_hat, 0.0025, 1e-15);
  EXPECT_NEAR(b.est().theta_hat_rad, theta_hat, 1e-15);
  // (11) at rest with u_prev = 0: delta_hat' = -alpha (0 + 0 - 0 + 0) = 0, so delta_hat = 0.
  EXPECT_NEAR(b.est().delta_hat, 0.0, 1e-15);
  // (15): u = k/n*0 - kp (0 - theta_hat) - kv/km*0 + 0 = 0.2 * 0.0025 = 5e-4
  const double u = p.model.k / p.model.n * 0.0 - p.gains.kp * (0.0 - theta_hat) - 0.0 + 0.0;
  EXPECT_NEAR(u, 5e-4, 1e-15);
  EXPECT_NEAR(cmd.fma[0].u, u, 1e-15);
  EXPECT_EQ(cmd.fma[0].saturated, 0);
}

TEST(Regulator, PaperSimBentArmThreeTicksOfEquations11_12_15) {
  // Paper values: k = 5, n = 3, R = 0.1, kp = 0.2, km = kv = 10, alpha = 1, kI = 5, L = 1.
  const Preset p = *find_preset("paper-sim");
  const double k = 5.0, n = 3.0, r = 0.1, kp = 0.2, kv_km = 1.0, ki = 5.0;
  Bench b(p, joints(0.3));
  // reset: theta_hat = theta = 0.3; delta_hat = -k theta / n = -0.5 (equilibrium of (11) at u = 0)
  EXPECT_NEAR(b.est().theta_hat_rad, 0.3, 1e-12);
  EXPECT_NEAR(b.est().delta_hat, -0.5, 1e-12);
  b.reg.set_target(Vec3(0.5, 1.0, 0.0));

  // tick 1: (11) rate = -(k 0.3/3 + 0 - 0 + (-0.5)) = 0, delta_hat stays -0.5
  //         (12) theta_hat = 0.3 + kI (0.5 - x(0.3)) dt
  //         (15) u = 0.5 - kp (0.3 - theta_hat) - 0 - 0.5 = kp (theta_hat - 0.3)
  const double step = ki * (0.5 - paper_x(0.3)) * kDt;
  const double th1 = 0.3 + step;
  const double u1 = kp * (th1 - 0.3);
  b.tick();
  EXPECT_NEAR(b.est().theta_hat_rad, th1, 1e-12);
  EXPECT_NEAR(b.est().delta_hat, -0.5, 1e-12);
  EXPECT_NEAR(b.cmd.fma[0].u, u1, 1e-12);

  // tick 2: (11) rate = -(0.5 - u1 - 0.5) = u1 (the sign of (10)-(11): applied u that did not
  //         move the arm reads as a disturbance against it), delta_hat = -0.5 + u1 dt
  const double dh2 = -0.5 + u1 * kDt;
  const double th2 = th1 + step;
  const double u2 = k / n * 0.3 - kp * (0.3 - th2) + dh2;
  b.tick();
  EXPECT_NEAR(b.est().delta_hat, dh2, 1e-12);
  EXPECT_NEAR(b.est().theta_hat_rad, th2, 1e-12);
  EXPECT_NEAR(b.cmd.fma[0].u, u2, 1e-12);

  // tick 3: the arm moved to 0.301 in one period: theta' = 0.001 / 0.001 = 1 rad/s (paper-sim
  //         has no derivative filter), which enters (11) through R theta'/n and (15) through kv/km.
  b.q = joints(0.301);
  const double theta_dot = 1.0;
  const double dh3 = dh2 - (k * 0.301 / n + r * theta_dot / n - u2 + dh2) * kDt;
  const double th3 = th2 + ki * (0.5 - paper_x(0.301)) * kDt;
  const double u3 = k / n * 0.301 - kp * (0.301 - th3) - kv_km * theta_dot + dh3;
  b.tick();
  EXPECT_NEAR(b.est().theta_dot_rad_s, theta_dot, 1e-9);
  EXPECT_NEAR(b.est().delta_hat, dh3, 1e-12);
  EXPECT_NEAR(b.est().theta_hat_rad, th3, 1e-12);
  EXPECT_NEAR(b.cmd.fma[0].u, u3, 1e-9);
}

// --- delta_hat at reset ----------------------------------------------------------------------

TEST(Regulator, ResetStartsDeltaHatAtMinusKThetaOverNInKpa) {
  const Preset p = *find_preset("fma-1");
  // fma-1: k = 3 * 2.0 / 1.45 bar/rad, n = 3, u in bar (100 kPa): held bent by 0.6 rad in plane 0,
  // delta_hat = -k theta / n = -(6 / 1.45) * 0.6 / 3 bar = -0.827586 bar = -82.7586 kPa.
  const double expected_kpa = -(6.0 / 1.45) * 0.6 / 3.0 * 100.0;
  ASSERT_NEAR(p.model.k, 6.0 / 1.45, 1e-12);
  ASSERT_EQ(p.model.u_unit_kpa, 100.0);
  Bench b(p, joints(0.6, 0.0));
  EXPECT_NEAR(b.est().delta_hat, expected_kpa, 1e-9);
  EXPECT_NEAR(b.est().theta_hat_rad, 0.6, 1e-12);
  EXPECT_NEAR(b.est().phi_hat_rad, 0.0, 1e-12);
}

// Fails at the time of writing: reset() projects the measured bend on the plane phi_hat had
// before the reset (fixed_phi_rad = 0) instead of the measured plane it then starts phi_hat at,
// so theta_hat, delta_hat and the previous theta for theta' all start at theta cos(phi):
// theta_hat = 0.5266, delta_hat = -72.63 kPa, and the first command is -8.8 kPa.
TEST(Regulator, ResetInABentPlaneStartsAtEquilibriumSoTheFirstCommandIsZero) {
  // Held bent by 0.6 rad in plane 0.5 rad (> the phi gate), target = the tip where it is: the
  // estimates start at the measured (theta, phi) = (0.6, 0.5), so the commanded plane is the
  // bending plane and the in-plane bend is the full 0.6 rad. delta_hat must then be
  // -k 0.6 / n (in kPa: -82.7586), the equilibrium of (11) for u = 0, and the first command
  // u = k/n 0.6 - kp (0.6 - 0.6) - 0 + delta_hat = 0: the reset does not kick the arm.
  const Preset p = *find_preset("fma-1");
  const JointVars q = joints(0.6, 0.5);
  Bench b(p, q);
  EXPECT_NEAR(b.est().phi_hat_rad, 0.5, 1e-9);
  EXPECT_NEAR(b.est().theta_hat_rad, 0.6, 1e-9);
  EXPECT_NEAR(b.est().delta_hat, -(6.0 / 1.45) * 0.6 / 3.0 * 100.0, 1e-6);
  b.reg.set_target(tip_position(chain_model(p), q));
  b.tick();
  EXPECT_NEAR(b.est().theta_dot_rad_s, 0.0, 1e-9);  // the arm has not moved
  EXPECT_NEAR(b.cmd.fma[0].u, 0.0, 1e-6) << "kPa";
}

// paper-sim with a default RBFNN that fits after 200 pairs.
Preset fitting_preset() {
  Preset p = *find_preset("paper-sim");
  p.rbfnn_default.first_batch = 200;
  return p;
}

// Target x* = 0.5; the RBFNN fits on a sweep of theta over [0.1, 1.1] (x over [0.066, 0.65],
// bracketing x*), then the arm is held at 0.3: the jump from the sweep's 1.1 rad saturates one
// command through kv/km theta'; a second tick at rest clears it, so the anti-windup does not hold
// the next step back.
void fit_rbfnn_then_hold(Bench& b) {
  b.reg.set_target(Vec3(0.5, 1.0, 0.0));
  b.reg.set_estimator(EstimatorKind::kRbfnn);
  for (int i = 0; i < 200; ++i) {
    b.q = joints(0.1 + 1.0 * (i % 50) / 49.0);
    b.tick();
  }
  ASSERT_TRUE(b.reg.rbfnn_fitted());
  b.q = joints(0.3);
  b.tick();
  b.tick();
  ASSERT_EQ(b.cmd.fma[0].saturated, 0);
}

// --- bumpless estimator switch -----------------------------------------------------------------

TEST(Regulator, SwitchingEstimatorsIsBumpless) {
  const Preset p = *find_preset("paper-sim");
  Bench b(p, joints(0.3));
  b.reg.set_target(Vec3(0.5, 1.0, 0.0));
  for (int i = 0; i < 200; ++i) b.tick();
  // held at 0.3: every tick theta_hat grows by kI (0.5 - x(0.3)) / L dt
  const double step = p.gains.ki * (0.5 - paper_x(0.3)) / observer_length(p) * kDt;
  EXPECT_NEAR(b.est().theta_hat_rad, 0.3 + 200 * step, 1e-9);

  double before = b.est().theta_hat_rad;
  b.reg.set_estimator(EstimatorKind::kRbfnn);
  EXPECT_EQ(b.reg.estimator(), EstimatorKind::kRbfnn);
  EXPECT_EQ(b.est().theta_hat_rad, before);  // the switch itself moves nothing
  b.tick();
  EXPECT_NEAR(b.est().theta_hat_rad, before + step, 1e-12);
  for (int i = 0; i < 50; ++i) b.tick();

  before = b.est().theta_hat_rad;
  b.reg.set_estimator(EstimatorKind::kIntegral);
  b.tick();
  EXPECT_NEAR(b.est().theta_hat_rad, before + step, 1e-12);
}

TEST(Regulator, SwitchingFromAFittedRbfnnKeepsItsEstimate) {
  // A fitted RBFNN sets theta_hat to its prediction for x* (far from where the arm is held); the
  // integral observer must take over from that value and move on by one step of (12).
  Bench b(fitting_preset(), joints(0.2));
  fit_rbfnn_then_hold(b);
  const Preset& p = b.preset;
  const double fitted = b.est().theta_hat_rad;
  // the fit is the inverse map: x(theta_hat) = 0.5 near theta = 0.81
  EXPECT_NEAR(fitted, paper_inverse(0.5), 5e-3);
  b.reg.set_estimator(EstimatorKind::kIntegral);
  b.tick();
  EXPECT_NEAR(b.est().theta_hat_rad, fitted + p.gains.ki * (0.5 - paper_x(0.3)) * kDt, 1e-12);
}

TEST(Regulator, SelectingAnotherRbfnnSetStartsAFreshNetworkFromTheCurrentEstimate) {
  // A fitted default network is replaced by the paper set at run time: the data is cleared, the
  // estimate does not move at the switch, and the next tick is one step of (12) from it (the
  // integral observer acts until the new network's first fit).
  Bench b(fitting_preset(), joints(0.2));
  fit_rbfnn_then_hold(b);
  const Preset& p = b.preset;
  const double fitted = b.est().theta_hat_rad;
  b.reg.select_rbfnn_set(RbfnnSet::kPaper);
  EXPECT_EQ(b.reg.rbfnn_params().set, RbfnnSet::kPaper);
  EXPECT_STREQ(to_string(b.reg.rbfnn_params().set), "paper");
  EXPECT_EQ(b.reg.rbfnn_params().neurons, p.rbfnn_paper.neurons);
  EXPECT_FALSE(b.reg.rbfnn_fitted());
  EXPECT_EQ(b.reg.estimator(), EstimatorKind::kRbfnn);
  EXPECT_EQ(b.est().theta_hat_rad, fitted);
  b.tick();
  EXPECT_NEAR(b.est().theta_hat_rad, fitted + p.gains.ki * (0.5 - paper_x(0.3)) * kDt, 1e-12);
  b.reg.select_rbfnn_set(RbfnnSet::kDefault);
  EXPECT_EQ(b.reg.rbfnn_params().set, RbfnnSet::kDefault);
}

TEST(Regulator, AnEstimatorAndSetChangeRestartsTheObserversOnce) {
  // The loop's estimator command with a new set is one hand-over: the networks forget and the
  // observers restart from the current estimates once, not once per setter.
  Bench b(fitting_preset(), joints(0.2));
  fit_rbfnn_then_hold(b);
  const long before = b.reg.learning_restarts();
  b.reg.set_estimator(EstimatorKind::kRbfnnResidual, RbfnnSet::kPaper);
  EXPECT_EQ(b.reg.learning_restarts(), before + 1);
  EXPECT_EQ(b.reg.estimator(), EstimatorKind::kRbfnnResidual);
  EXPECT_EQ(b.reg.rbfnn_params().set, RbfnnSet::kPaper);
  EXPECT_FALSE(b.reg.rbfnn_fitted());
  b.reg.set_estimator(EstimatorKind::kRbfnnResidual);  // nothing changes
  EXPECT_EQ(b.reg.learning_restarts(), before + 1);
  b.reg.select_rbfnn_set(RbfnnSet::kDefault);  // a set alone: once
  EXPECT_EQ(b.reg.learning_restarts(), before + 2);
  b.reg.set_estimator(EstimatorKind::kIntegral);  // an estimator alone: once
  EXPECT_EQ(b.reg.learning_restarts(), before + 3);
}

TEST(Regulator, SelectingAnRbfnnSetDoesNotAllocate) {
  for (const std::string& name : preset_names()) {
    Bench b(*find_preset(name), joints(0.2, 0.1, 0.2));
    const long before = testing::t_allocations;
    for (int i = 0; i < 4; ++i) {
      b.reg.select_rbfnn_set(i % 2 == 0 ? RbfnnSet::kPaper : RbfnnSet::kDefault);
      b.reg.set_estimator(kEstimatorKinds[i % 4], i % 2 == 0 ? RbfnnSet::kDefault : RbfnnSet::kPaper);
    }
    EXPECT_EQ(testing::t_allocations, before) << name;
  }
}

// --- anti-windup -------------------------------------------------------------------------------

TEST(Regulator, ObserverFreezesWhileSaturatedAtTheTopAndUnwindsOnNegativeError) {
  Preset p = *find_preset("paper-sim");
  p.anti_windup = true;   // paper-sim runs (12) as written unless asked (next test)
  p.limits.u_max = 0.01;  // u = kp theta_hat + delta_hat reaches it after ~20 ticks
  Bench b(p, joints(0.0));
  b.reg.set_target(Vec3(0.5, 1.0, 0.0));
  int ticks = 0;
  while (b.tick().fma[0].saturated == 0 && ticks < 1000) ++ticks;
  ASSERT_EQ(b.cmd.fma[0].saturated, 1) << "never saturated";
  EXPECT_EQ(b.cmd.fma[0].u, 0.01);
  const double frozen = b.est().theta_hat_rad;
  for (int i = 0; i < 100; ++i) {
    b.tick();
    ASSERT_EQ(b.cmd.fma[0].saturated, 1);
    EXPECT_EQ(b.est().theta_hat_rad, frozen) << "tick " << i;
  }
  // error -0.5: lowering theta_hat relieves the saturation, so it integrates again:
  // theta_hat = frozen + kI (-0.5 - 0) / 1 * dt = frozen - 0.0025
  b.reg.set_target(Vec3(-0.5, 1.0, 0.0));
  b.tick();
  EXPECT_NEAR(b.est().theta_hat_rad, frozen - 0.0025, 1e-12);
  b.tick();
  EXPECT_NEAR(b.est().theta_hat_rad, frozen - 0.0050, 1e-12);
}

// paper-sim's default: (12) as the paper writes it keeps integrating while u saturates and
// past the theta limits; the FMA presets, where real limits exist, have anti-windup on.
TEST(Regulator, PaperSimIntegratesThroughSaturationAndPastTheLimitsByDefault) {
  EXPECT_FALSE(find_preset("paper-sim")->anti_windup);
  EXPECT_TRUE(find_preset("fma-1")->anti_windup);
  EXPECT_TRUE(find_preset("fma-2")->anti_windup);
  EXPECT_TRUE(Regulator(*find_preset("fma-1")).anti_windup());
  Preset p = *find_preset("paper-sim");
  p.limits.u_max = 0.01;
  Bench b(p, joints(0.0));
  EXPECT_FALSE(b.reg.anti_windup());
  b.reg.set_target(Vec3(0.5, 1.0, 0.0));
  // (12) with the arm held straight (x = 0): theta_hat grows by kI * 0.5 / 1 * dt = 2.5 mrad a
  // tick, saturated or not, for 1000 ticks: 2.5 rad, past the 1.45 rad limit.
  bool saturated = false;
  for (int i = 1; i <= 1000; ++i) {
    b.tick();
    saturated = saturated || b.cmd.fma[0].saturated == 1;
    ASSERT_NEAR(b.est().theta_hat_rad, 0.0025 * i, 1e-9) << "tick " << i;
  }
  EXPECT_TRUE(saturated);
  EXPECT_GT(b.est().theta_hat_rad, 1.45);
  // Switched on at run time: back inside the limit at the next tick, then frozen (saturated).
  b.reg.set_anti_windup(true);
  b.tick();
  EXPECT_EQ(b.est().theta_hat_rad, 1.45);
  b.tick();
  EXPECT_EQ(b.est().theta_hat_rad, 1.45);
  // and off again: integrating from there
  b.reg.set_anti_windup(false);
  b.tick();
  EXPECT_NEAR(b.est().theta_hat_rad, 1.4525, 1e-12);
}

TEST(Regulator, FmaObserverFreezesWhileChambersSaturate) {
  Preset p = *find_preset("fma-1");
  p.shaping = false;  // (12) on the target's error, as derived here
  p.limits.p_max_kpa = 5.0;
  Bench b(p, joints(0.0));
  const Vec3 far = tip_position(chain_model(p), joints(1.2, 0.0));
  b.reg.set_target(far);
  int ticks = 0;
  while (b.tick().fma[0].saturated == 0 && ticks < 5000) ++ticks;
  ASSERT_EQ(b.cmd.fma[0].saturated, 1) << "never saturated";
  const double frozen = b.est().theta_hat_rad;
  EXPECT_LT(frozen, 1.0);  // well short of the target's 1.2 rad
  for (int i = 0; i < 100; ++i) {
    b.tick();
    ASSERT_EQ(b.cmd.fma[0].saturated, 1);
    EXPECT_EQ(b.est().theta_hat_rad, frozen);
  }
  // a target 1 cm short of the arm's x: (12) lowers theta_hat by kI * 0.01 / 0.05 * dt = 2e-3
  const Vec3 tip = tip_position(chain_model(p), joints(0.0));
  b.reg.set_target(Vec3(tip.x() - 0.01, tip.y(), tip.z()));
  b.tick();
  EXPECT_NEAR(b.est().theta_hat_rad, frozen - 10.0 * 0.01 / 0.05 * kDt, 1e-12);
}

// --- theta limits ------------------------------------------------------------------------------

TEST(Regulator, EstimatesStayWithinTheLimitsForHugeErrors) {
  Preset p = *find_preset("paper-sim");
  p.anti_windup = true;  // the limits are the anti-windup's (off by default on paper-sim)
  for (double x : {5.0, -5.0}) {
    Bench b(p, joints(0.0));
    b.reg.set_target(Vec3(x, 1.0, 0.0));
    for (int i = 0; i < 2000; ++i) {
      b.tick();
      ASSERT_GE(b.est().theta_hat_rad, -1.45);
      ASSERT_LE(b.est().theta_hat_rad, 1.45);
    }
    // 25 mrad per tick reaches the limit after 58 ticks and stays there
    EXPECT_EQ(b.est().theta_hat_rad, x > 0 ? 1.45 : -1.45) << "x* = " << x;
  }

  // fma-1 bends one way only (theta >= 0) and turns its plane within [-1.3, 1.3]. Chambers are
  // made strong enough not to saturate, so only the limits stop the observers.
  Preset fma = *find_preset("fma-1");
  fma.limits.p_max_kpa = 1e6;
  fma.shaping = false;  // (12) on the target's error, as derived here
  {
    // from 0.3 rad towards x* = -1 m: (12) pushes theta_hat down by 0.2 rad a tick, to 0
    Bench b(fma, joints(0.3, 0.0));
    b.reg.set_target(Vec3(-1.0, 0.02, 0.0));
    for (int i = 0; i < 500; ++i) {
      b.tick();
      ASSERT_GE(b.est().theta_hat_rad, 0.0);
    }
    EXPECT_EQ(b.est().theta_hat_rad, 0.0);
  }
  for (double z : {1.0, -1.0}) {
    // in plane 0, the in-plane bend 0.6 cos(phi_hat) stays above the 0.1 rad phi gate up to
    // |phi_hat| = 1.3 (0.6 cos 1.3 = 0.16), so only the limit stops phi_hat
    const JointVars q = joints(0.6, 0.0);
    Bench b(fma, q);
    const Vec3 tip = tip_position(chain_model(fma), q);
    b.reg.set_target(Vec3(tip.x(), tip.y(), z));
    for (int i = 0; i < 500; ++i) {
      b.tick();
      ASSERT_LE(std::abs(b.est().phi_hat_rad), 1.3 + 1e-15);
    }
    EXPECT_EQ(b.est().phi_hat_rad, z > 0 ? 1.3 : -1.3);
  }
}

// --- fma allocation ----------------------------------------------------------------------------

// The command's pressures realise its u in its plane (negative u: the opposite plane) within
// [0, p_max].
void expect_pressures_realise(const Command& cmd, const FmaEstimate& e, double p_max, const char* what) {
  const FmaCommand& c = cmd.fma[0];
  for (double pk : c.pressure_kpa) {
    EXPECT_GE(pk, -1e-12) << what;
    EXPECT_LE(pk, p_max + 1e-9) << what;
  }
  EXPECT_NEAR(*std::min_element(c.pressure_kpa.begin(), c.pressure_kpa.end()), 0.0, 1e-9) << what;
  const PolarInput polar = input_from_pressures(c.pressure_kpa);
  EXPECT_NEAR(polar.u, std::abs(c.u), 1e-9) << what;
  EXPECT_NEAR(c.phi_rad, e.phi_hat_rad, 1e-15) << what;
  if (std::abs(c.u) > 1e-6) {
    const double plane = c.u > 0.0 ? c.phi_rad : c.phi_rad + std::numbers::pi;
    EXPECT_NEAR(angle_diff(polar.phi_rad, plane), 0.0, 1e-9) << what << ": u = " << c.u;
  }
}

TEST(Regulator, FmaPressuresRealiseTheCommand) {
  Preset p = *find_preset("fma-1");
  p.shaping = false;  // (12) on the target's error, as derived here
  const ChainModel chain = chain_model(p);
  {
    // held at (0.3, 0.4), target at (0.9, 0.4): theta_hat rises, u > 0 in plane phi_hat.
    Bench b(p, joints(0.3, 0.4));
    b.reg.set_target(tip_position(chain, joints(0.9, 0.4)));
    for (int i = 0; i < 300; ++i) {
      b.tick();
      expect_pressures_realise(b.cmd, b.est(), p.limits.p_max_kpa, "positive");
    }
    EXPECT_GT(b.cmd.fma[0].u, 1.0);
    EXPECT_EQ(b.cmd.fma[0].saturated, 0);
  }
  {
    // held at (0.6, 0), target at (0.1, 0): theta_hat falls below theta, so
    // u = -kp (theta - theta_hat) + ... < 0: the opposite chambers bend it back (phi + pi).
    Bench b(p, joints(0.6, 0.0));
    b.reg.set_target(tip_position(chain, joints(0.1, 0.0)));
    for (int i = 0; i < 300; ++i) {
      b.tick();
      expect_pressures_realise(b.cmd, b.est(), p.limits.p_max_kpa, "negative");
    }
    EXPECT_LT(b.cmd.fma[0].u, -1.0);
    const PolarInput polar = input_from_pressures(b.cmd.fma[0].pressure_kpa);
    EXPECT_NEAR(std::abs(angle_diff(polar.phi_rad, b.est().phi_hat_rad)), std::numbers::pi, 1e-9);
  }
  {
    // p_max = 20 kPa and a far target: saturated, the highest chamber at p_max exactly.
    Preset small = p;
    small.limits.p_max_kpa = 20.0;
    Bench b(small, joints(0.2, -0.7));
    b.reg.set_target(tip_position(chain, joints(1.4, -0.7)));
    for (int i = 0; i < 1000; ++i) {
      b.tick();
      expect_pressures_realise(b.cmd, b.est(), 20.0, "saturated");
    }
    EXPECT_EQ(b.cmd.fma[0].saturated, 1);
    const auto& pk = b.cmd.fma[0].pressure_kpa;
    EXPECT_NEAR(*std::max_element(pk.begin(), pk.end()), 20.0, 1e-9);
    EXPECT_NEAR(b.cmd.fma[0].u, max_input(b.est().phi_hat_rad, 20.0), 1e-9);
  }
}

// --- RBFNN -------------------------------------------------------------------------------------

TEST(Regulator, RbfnnFollowsTheIntegralObserverUntilItsFirstFit) {
  const Preset p = *find_preset("paper-sim");
  Regulator integral(p);
  Regulator rbfnn(p);
  const int first_batch = rbfnn.rbfnn_params().first_batch;
  ASSERT_GT(first_batch, 10);
  const Measurement start = measure(p, joints(0.2), 0.0);
  integral.reset(start);
  rbfnn.reset(start);
  rbfnn.set_estimator(EstimatorKind::kRbfnn);
  const Vec3 target(0.5, 1.0, 0.0);
  integral.set_target(target);
  rbfnn.set_target(target);

  // A sweep of theta over [0.1, 1.1] (x from 0.066 to 0.65 brackets x* = 0.5); every 7th
  // measurement is a repeat without a new frame, which must not count as a pair.
  Command a, c;
  int fresh = 0;
  double t = 0.0;
  for (int i = 0; fresh < first_batch - 1; ++i) {
    t += kDt;
    const bool is_fresh = i % 7 != 6;
    const Measurement m = measure(p, joints(0.6 + 0.5 * std::sin(0.01 * i)), t, is_fresh);
    fresh += is_fresh ? 1 : 0;
    integral.update(m, a);
    rbfnn.update(m, c);
    ASSERT_EQ(rbfnn.estimates()[0].theta_hat_rad, integral.estimates()[0].theta_hat_rad) << "tick " << i;
    ASSERT_EQ(c.fma[0].u, a.fma[0].u) << "tick " << i;
  }
  EXPECT_FALSE(rbfnn.rbfnn_fitted());
  // a stale frame adds nothing
  rbfnn.update(measure(p, joints(0.6), t, false), c);
  EXPECT_FALSE(rbfnn.rbfnn_fitted());
  // the first_batch-th fresh pair fits; x = 0.5 lies inside the data: theta_hat = the inverse map
  t += kDt;
  rbfnn.update(measure(p, joints(0.6), t), c);
  EXPECT_TRUE(rbfnn.rbfnn_fitted());
  t += kDt;
  rbfnn.update(measure(p, joints(0.6), t), c);
  EXPECT_NEAR(rbfnn.estimates()[0].theta_hat_rad, paper_inverse(0.5), 5e-3);
  EXPECT_NEAR(paper_inverse(0.5), 0.81, 0.01);  // sanity of the hand formula
}

// --- Jacobian mapping (fma-2) -----------------------------------------------------------------

TEST(Regulator, JacobianMappingStartsFromTheModelJointsOfTheTarget) {
  Preset p = *find_preset("fma-2");
  p.shaping = false;  // the feed-forward at once (shaped: the next tests)
  ASSERT_EQ(p.mapping, MappingKind::kJacobian);
  const ChainModel chain = chain_model(p);
  const Vec3 target = tip_position(chain, joints(0.6, 0.4, 0.3));
  const Reach r = reach(p, target);
  ASSERT_TRUE(r.reachable);
  // the model's inverse kinematics puts the model tip on the target
  ASSERT_LT((tip_position(chain, r.joints) - target).norm(), 1e-6);

  Bench jac(p, joints(0.0));
  jac.reg.set_target(target, &r.joints);
  EXPECT_EQ(jac.est(0).theta_hat_rad, r.joints.theta_rad[0]);
  EXPECT_EQ(jac.est(1).theta_hat_rad, r.joints.theta_rad[1]);
  EXPECT_EQ(jac.est(0).phi_hat_rad, r.joints.phi_rad[0]);
  // the integral action goes on from there, with small steps
  jac.tick();
  EXPECT_NEAR(jac.est(0).theta_hat_rad, r.joints.theta_rad[0], 1e-2);
  EXPECT_NEAR(jac.est(1).theta_hat_rad, r.joints.theta_rad[1], 1e-2);
  EXPECT_NEAR(jac.est(0).phi_hat_rad, r.joints.phi_rad[0], 1e-2);

  // the paper's decoupled observers ignore the hint: estimates stay at the reset values
  // (theta = 0 measured; phi of a straight FMA = middle of [-1.5, 1.5] = 0)
  Bench dec(p, joints(0.0));
  dec.reg.set_mapping(MappingKind::kDecoupled);
  const FmaEstimate e0 = dec.est(0);
  const FmaEstimate e1 = dec.est(1);
  dec.reg.set_target(target, &r.joints);
  EXPECT_EQ(dec.est(0).theta_hat_rad, e0.theta_hat_rad);
  EXPECT_EQ(dec.est(1).theta_hat_rad, e1.theta_hat_rad);
  EXPECT_EQ(dec.est(0).phi_hat_rad, e0.phi_hat_rad);
  EXPECT_EQ(dec.est(0).theta_hat_rad, 0.0);
  EXPECT_EQ(dec.est(0).phi_hat_rad, 0.0);
}

// --- rbfnn-residual and rbfnn-joint ------------------------------------------------------------

// A paper-sim arm that bends to theta_hat less a constant 0.05 rad (what an unmodelled load does
// to the plain RBFNN: its W Phi(x*) is the inverse map, so the tip rests off x*). Fits on a sweep
// first, then runs the toy loop; returns the final x error.
double toy_loop_error(EstimatorKind kind) {
  auto b = std::make_unique<Bench>(fitting_preset(), joints(0.2));
  b->reg.set_target(Vec3(0.5, 1.0, 0.0));
  b->reg.set_estimator(kind);
  for (int i = 0; i < 200; ++i) {
    b->q = joints(0.1 + 1.0 * (i % 50) / 49.0);
    b->tick();
  }
  EXPECT_TRUE(b->reg.rbfnn_fitted());
  // 3 s: the sweep's pairs stay in the default set's 4000-pair window, so x* stays inside the
  // data and the plain network keeps predicting.
  for (int i = 0; i < 3000; ++i) {
    b->q = joints(b->est().theta_hat_rad - 0.05);
    b->tick();
  }
  return 0.5 - paper_x(b->q.theta_rad[0]);
}

TEST(Regulator, ResidualIntegralRemovesTheBiasThatThePlainRbfnnLeaves) {
  const double plain = toy_loop_error(EstimatorKind::kRbfnn);
  const double residual = toy_loop_error(EstimatorKind::kRbfnnResidual);
  // plain: x(theta* - 0.05) with dx/dtheta ~ 0.55 at theta* = 0.81: ~ 27 mm on the unit arm
  EXPECT_GT(std::abs(plain), 0.02);
  EXPECT_LT(std::abs(residual), 1e-3);  // and falling
}

TEST(Regulator, ResidualHandsOverBumplessAtTheFirstFitThenFeedsForwardANewTarget) {
  const Preset p = fitting_preset();
  Regulator integral(p);
  auto residual = std::make_unique<Regulator>(p);
  const Measurement start = measure(p, joints(0.2), 0.0);
  integral.reset(start);
  residual->reset(start);
  residual->set_estimator(EstimatorKind::kRbfnnResidual);
  integral.set_target(Vec3(0.5, 1.0, 0.0));
  residual->set_target(Vec3(0.5, 1.0, 0.0));
  Command a, c;
  double t = 0.0;
  // Until its first fit the residual estimator is (12): the same estimate every tick.
  double previous = 0.0;
  for (int i = 0; i < p.rbfnn_default.first_batch; ++i) {
    t += kDt;
    const Measurement m = measure(p, joints(0.1 + 1.0 * (i % 50) / 49.0), t);
    previous = residual->estimates()[0].theta_hat_rad;
    integral.update(m, a);
    residual->update(m, c);
    if (i + 1 < p.rbfnn_default.first_batch) {
      ASSERT_NEAR(residual->estimates()[0].theta_hat_rad, integral.estimates()[0].theta_hat_rad, 1e-12) << i;
    }
  }
  ASSERT_TRUE(residual->rbfnn_fitted());
  // At the fit theta_hat does not jump: the offset to the network decays over handover_s (0.3 s),
  // so a tick moves it by at most |offset| dt / 0.3 s plus a step of (12).
  const double offset = previous - paper_inverse(0.5);
  ASSERT_GT(std::abs(offset), 0.1);  // the plain RBFNN would jump by this much
  EXPECT_LT(std::abs(residual->estimates()[0].theta_hat_rad - previous), std::abs(offset) * kDt / 0.3 + 1e-3);
  // A new target inside the data: theta_hat moves at once by what the network says separates them.
  const double before = residual->estimates()[0].theta_hat_rad;
  residual->set_target(Vec3(0.4, 1.0, 0.0));
  t += kDt;
  residual->update(measure(p, joints(0.3), t), c);
  EXPECT_NEAR(residual->estimates()[0].theta_hat_rad - before, paper_inverse(0.4) - paper_inverse(0.5), 5e-3);
}

TEST(Regulator, JointNetworkWithTheModelPriorFeedsTheModelInverseForwardAtOnce) {
  // The default set starts rbfnn-joint from the model's inverse kinematics: from rest, a target
  // moves theta_hat and phi_hat to (about) the model joints of the target before any pair is in.
  const Preset p = *find_preset("fma-1");
  ASSERT_TRUE(p.rbfnn_default.model_prior);
  auto b = std::make_unique<Bench>(p, joints(0.0));
  b->reg.set_estimator(EstimatorKind::kRbfnnJoint);
  EXPECT_FALSE(b->reg.rbfnn_fitted());
  b->tick();
  const JointVars want = joints(0.7, 0.3);
  b->reg.set_target(tip_position(chain_model(p), want));
  b->tick();
  EXPECT_NEAR(b->est().theta_hat_rad, 0.7, 0.03);
  EXPECT_NEAR(b->est().phi_hat_rad, 0.3, 0.05);  // the prior alone; (12) removes the rest
  // the same without the prior (the paper set's structure): nothing learnt, theta_hat stays put
  Preset literal = p;
  literal.rbfnn_default.model_prior = false;
  auto c = std::make_unique<Bench>(literal, joints(0.0));
  c->reg.set_estimator(EstimatorKind::kRbfnnJoint);
  c->tick();
  c->reg.set_target(tip_position(chain_model(p), want));
  c->tick();
  EXPECT_LT(c->est().theta_hat_rad, 0.05);
}

TEST(Regulator, JointNetworkLearnsTheMeasuredInverseMapOfFma1) {
  Preset p = *find_preset("fma-1");
  p.rbfnn_default.model_prior = false;  // the network alone, on the pairs
  p.rbfnn_default.first_batch = 600;
  p.rbfnn_default.window = 600;
  auto b = std::make_unique<Bench>(p, joints(0.3, 0.2));
  b->reg.set_estimator(EstimatorKind::kRbfnnJoint);
  const JointVars want = joints(0.7, 0.3);
  const Vec3 target = tip_position(chain_model(p), want);
  b->reg.set_target(target);
  // The arm visits a grid of bends and planes around the target, one pose per tick.
  for (int i = 0; i < 600; ++i) {
    b->q = joints(0.3 + 0.8 * (i % 20) / 19.0, -0.5 + 1.4 * (i / 20) / 29.0);
    b->tick();
  }
  ASSERT_TRUE(b->reg.rbfnn_fitted());
  const JointRbfnn& net = b->reg.joint_rbfnn();
  EXPECT_EQ(net.inputs(), 2);   // x and z
  EXPECT_EQ(net.outputs(), 2);  // theta1 and phi1
  const JointRbfnn::Output got = net.predict(JointRbfnn::Input(target.x(), target.z(), 0.0));
  EXPECT_NEAR(got[0], 0.7, 0.01);
  EXPECT_NEAR(got[1], 0.3, 0.01);
}

TEST(Regulator, EveryEstimatorUpdatesWithoutAllocatingThroughFitsAndRefits) {
  // Every estimator of kEstimatorKinds (integral, rbfnn, rbfnn-residual, rbfnn-joint), with either
  // mapping, on every preset; the learned ones through their first fit and refits, and a few
  // held (stale) frames among them.
  for (const std::string& name : preset_names()) {
    for (const EstimatorKind kind : kEstimatorKinds) {
      for (const MappingKind mapping : {MappingKind::kDecoupled, MappingKind::kJacobian}) {
        Preset p = *find_preset(name);
        p.rbfnn_default.first_batch = 100;
        p.rbfnn_default.batch = 20;
        p.rbfnn_default.window = 150;
        auto b = std::make_unique<Bench>(p, joints(0.3, 0.2, 0.3));
        b->reg.set_mapping(mapping);
        b->reg.set_estimator(kind);
        b->reg.set_target(tip_position(chain_model(p), joints(0.6, 0.2, 0.3)));
        std::vector<Measurement> frames;
        for (int i = 0; i < 400; ++i) {
          const double s = 0.3 + 0.4 * (i % 40) / 39.0;
          frames.push_back(measure(p, joints(s, 0.2 + 0.3 * s, 0.9 - s), (i + 1) * kDt));
          frames.back().hold = i % 97 == 96;
        }
        const long before = testing::t_allocations;
        for (const Measurement& m : frames) b->reg.update(m, b->cmd);
        EXPECT_EQ(testing::t_allocations, before) << name << " " << to_string(kind);
        if (is_rbfnn(kind)) {
          EXPECT_TRUE(b->reg.rbfnn_fitted()) << name << " " << to_string(kind);
        }
      }
    }
  }
}

// --- reference shaping -------------------------------------------------------------------------

TEST(Regulator, ShapingIsOnForFma2Only) {
  EXPECT_FALSE(find_preset("paper-sim")->shaping) << "the paper's equations as written";
  EXPECT_FALSE(find_preset("fma-1")->shaping) << "measured: no gain on fma-1";
  EXPECT_TRUE(find_preset("fma-2")->shaping);
  // Off, the estimators regulate to the target itself, from the first tick.
  Bench b(*find_preset("paper-sim"), joints(0.3));
  EXPECT_FALSE(b.reg.shaping());
  b.reg.set_target(Vec3(0.5, 0.0, 0.0));
  b.tick();
  EXPECT_EQ(b.reg.reference(), b.reg.target());
}

TEST(Regulator, ShapedReferenceStartsAtTheTipFreezesOnHoldAndJumpsWhenTurnedOff) {
  Preset p = *find_preset("fma-1");
  p.shaping = true;
  Bench b(p, joints(0.6, 0.3));
  const Vec3 tip = b.reg.reference();
  const Vec3 measured = measure(p, b.q, 0.0).tip[0].position_m;
  EXPECT_EQ(tip.x(), measured.x()) << "reset starts the reference at the measured tip";
  EXPECT_EQ(tip.z(), measured.z());
  const Vec3 target = tip + Vec3(0.004, 0.0, 0.002);
  b.reg.set_target(target);
  EXPECT_EQ(b.reg.target(), target) << "the target stays what was asked";
  for (int i = 0; i < 100; ++i) b.tick();
  const Vec3 moving = b.reg.reference();
  EXPECT_GT((moving - tip).norm(), 1e-5);
  // 100 ticks of the acceleration bound: a dt^2 (1 + 2 + ... + 100)
  EXPECT_NEAR((moving - tip).norm(), p.shaping_limits.accel_m_s2 * kDt * kDt * 5050.0, 1e-12)
      << "accelerating from rest";
  // A stale tracker holds everything: the reference too.
  Measurement stale = measure(p, b.q, b.t_s + kDt);
  stale.hold = true;
  for (int i = 0; i < 50; ++i) b.reg.update(stale, b.cmd);
  EXPECT_EQ(b.reg.reference(), moving);
  b.reg.set_shaping(false);
  EXPECT_EQ(b.reg.reference(), target) << "turned off, the reference is the target at once";
  b.reg.set_shaping(true);
  b.tick();
  EXPECT_EQ(b.reg.reference(), target) << "turned on again, it starts at rest on the target";
}

// Shaped, the Jacobian variant takes no jump to the model's joints of a new target once it has
// run (the integral action follows the moving reference); fresh from reset, with nothing learnt
// to lose, it takes them and the reference goes to the target with them. Unshaped, it always
// jumps.
TEST(Regulator, ShapedJacobianVariantJumpsToTheModelOnlyFreshFromReset) {
  const Preset p = *find_preset("fma-2");
  const Vec3 target = tip_position(chain_model(p), joints(0.6, 0.4, 0.3));
  const Reach r = reach(p, target);
  ASSERT_TRUE(r.reachable);
  Bench fresh(p, joints(0.0));
  ASSERT_TRUE(fresh.reg.shaping());
  fresh.reg.set_target(target, &r.joints);
  EXPECT_EQ(fresh.est(0).theta_hat_rad, r.joints.theta_rad[0]);
  EXPECT_EQ(fresh.reg.reference(), target);

  Bench b(p, joints(0.0));
  b.tick();
  const FmaEstimate e0 = b.est(0);
  const FmaEstimate e1 = b.est(1);
  b.reg.set_target(target, &r.joints);
  EXPECT_EQ(b.est(0).theta_hat_rad, e0.theta_hat_rad);
  EXPECT_EQ(b.est(1).theta_hat_rad, e1.theta_hat_rad);
  EXPECT_EQ(b.est(0).phi_hat_rad, e0.phi_hat_rad);
  b.tick();
  EXPECT_LT(std::abs(b.est(0).theta_hat_rad - e0.theta_hat_rad), 1e-4) << "small steps from where it was";
  EXPECT_NE(b.reg.reference(), target);
  b.reg.set_shaping(false);
  b.reg.set_target(target, &r.joints);
  EXPECT_EQ(b.est(0).theta_hat_rad, r.joints.theta_rad[0]);
  EXPECT_EQ(b.est(1).theta_hat_rad, r.joints.theta_rad[1]);
}

}  // namespace
}  // namespace softarm::control
