// Hand-derived values for eq. (15), (11) and (12).
#include "control/controller.hpp"

#include <gtest/gtest.h>

#include <cmath>

namespace softarm::control {
namespace {

const ModelParams kPaperModel{.n = 3, .k = 5.0, .r = 0.1, .length_m = 1.0, .mass_kg = 1.5};
const Gains kPaperGains{.kp = 0.2, .km = 10.0, .kv = 10.0, .alpha = 1.0, .ki = 5.0};

TEST(IdaPbc, InputIsEquation15) {
  IdaPbc law(kPaperModel, kPaperGains);
  // u = k/n theta - kp (theta - theta_hat) - kv/km theta' + delta_hat
  //   = 5/3 * 0.3 - 0.2 * (0.3 - 0.5) - 10/10 * 0.1 + 0 = 0.5 + 0.04 - 0.1 = 0.44
  EXPECT_NEAR(law.input(0.3, 0.1, 0.5), 0.44, 1e-15);
  law.reset(0.25);
  EXPECT_NEAR(law.input(0.3, 0.1, 0.5), 0.69, 1e-15);
}

TEST(IdaPbc, EstimateStepIsEquation11) {
  IdaPbc law(kPaperModel, kPaperGains);
  // rate = -alpha (k theta/n + R theta'/n - u + delta_hat) = -(0.5 + 0.1*0.1/3 - 0.44 + 0)
  law.update_estimate(0.3, 0.1, 0.44, 1e-3);
  EXPECT_NEAR(law.delta_hat(), -(0.5 + 0.01 / 3.0 - 0.44) * 1e-3, 1e-15);
}

TEST(IdaPbc, EstimateConvergesToQuasiStaticDisturbanceAtRateAlpha) {
  // With theta, theta' and u held, (11) is a first-order lag of rate alpha towards
  // u - k theta/n - R theta'/n: the matched disturbance that explains the static balance.
  Gains g = kPaperGains;
  g.alpha = 2.0;
  IdaPbc law(kPaperModel, g);
  const double target = 1.2 - 5.0 * 0.6 / 3.0;  // u - k theta / n
  const double dt = 1e-5;
  for (int i = 0; i < 100000; ++i) law.update_estimate(0.6, 0.0, 1.2, dt);  // 1 s
  EXPECT_NEAR(law.delta_hat(), target * (1.0 - std::exp(-2.0)), 1e-4);
  for (int i = 0; i < 1000000; ++i) law.update_estimate(0.6, 0.0, 1.2, dt);  // 11 s
  EXPECT_NEAR(law.delta_hat(), target, 1e-8);
}

TEST(IntegralObserver, IntegratesClampsAndFreezesOnSaturation) {
  IntegralObserver obs;
  EXPECT_TRUE(obs.anti_windup()) << "on unless a preset says otherwise";
  obs.set_limits(0.0, 1.0);
  obs.reset(0.5);
  obs.update(2.0, 0, 0.1);  // theta_hat' = kI (x* - x) = 2
  EXPECT_NEAR(obs.value(), 0.7, 1e-15);
  obs.update(2.0, +1, 0.1);  // saturated at the top: raising is frozen
  EXPECT_NEAR(obs.value(), 0.7, 1e-15);
  obs.update(-2.0, +1, 0.1);  // lowering the demand is allowed
  EXPECT_NEAR(obs.value(), 0.5, 1e-15);
  obs.update(-2.0, -1, 0.1);  // saturated at the bottom: lowering is frozen
  EXPECT_NEAR(obs.value(), 0.5, 1e-15);
  obs.update(100.0, 0, 1.0);  // clamped to the theta limit
  EXPECT_EQ(obs.value(), 1.0);
  obs.update(-100.0, 0, 1.0);
  EXPECT_EQ(obs.value(), 0.0);
}

// Anti-windup off: (12) as the paper writes it, theta_hat' = kI (x* - x), whatever the limits and
// the actuator say. Turned back on, the state is clamped into the limits at once.
TEST(IntegralObserver, WithoutAntiWindupIntegratesAsWritten) {
  IntegralObserver obs;
  obs.set_limits(0.0, 1.0);
  obs.set_anti_windup(false);
  EXPECT_FALSE(obs.anti_windup());
  obs.reset(0.5);
  obs.update(2.0, +1, 0.1);  // saturated at the top: integrates all the same
  EXPECT_NEAR(obs.value(), 0.7, 1e-15);
  obs.update(100.0, 0, 1.0);  // past the theta limit
  EXPECT_NEAR(obs.value(), 100.7, 1e-12);
  obs.update(-300.0, -1, 1.0);
  EXPECT_NEAR(obs.value(), -199.3, 1e-12);
  obs.set_anti_windup(true);
  EXPECT_EQ(obs.value(), 0.0);
  obs.set_anti_windup(false);
  obs.update(20.0, 0, 0.1);
  EXPECT_NEAR(obs.value(), 2.0, 1e-15);
  obs.set_anti_windup(true);
  EXPECT_EQ(obs.value(), 1.0);
}

}  // namespace
}  // namespace softarm::control
