// Stability report (20)/(23) against numbers worked out by hand.
#include "control/stability.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "control/presets.hpp"

namespace softarm::control {
namespace {

const Inequality& find(const StabilityReport& r, const std::string& id) {
  for (const Inequality& q : r.inequalities) {
    if (q.id == id) return q;
  }
  ADD_FAILURE() << "no inequality " << id;
  static const Inequality none;
  return none;
}

TEST(StabilityReport, PaperSimulationGainsPass) {
  // kp .2, km 10, kv 10, alpha 1, kI 5, R .1, m_T 1.5, sigma_min .3, |sigma_dot| <= .1.
  const Gains g{.kp = 0.2, .km = 10.0, .kv = 10.0, .alpha = 1.0, .ki = 5.0};
  ModelParams m;
  m.r = 0.1;
  m.mass_kg = 1.5;
  const StabilityReport r = stability_report(g, m, 0.3, 0.1);
  EXPECT_TRUE(r.ok);
  // (23a): 1 - 4 + 1 + 1/(10 * 0.1) = -1 -> margin 1; interval 2 +- sqrt(3 - 1) = 2 +- sqrt2.
  EXPECT_NEAR(find(r, "23a").lhs, -1.0, 1e-12);
  EXPECT_NEAR(find(r, "23a").margin, 1.0, 1e-12);
  EXPECT_TRUE(find(r, "23a").holds);
  EXPECT_TRUE(r.alpha_interval_exists);
  EXPECT_NEAR(r.alpha_min, 2.0 - std::sqrt(2.0), 1e-12);
  EXPECT_NEAR(r.alpha_max, 2.0 + std::sqrt(2.0), 1e-12);
  // (23b): rhs = 0.04/(2 * 10 * 0.027) + 0.1/0.09 = 2/27 + 10/9 = 32/27; margin 5 - 32/27.
  EXPECT_NEAR(find(r, "23b").rhs, 32.0 / 27.0, 1e-12);
  EXPECT_NEAR(find(r, "23b").margin, 5.0 - 32.0 / 27.0, 1e-12);
  EXPECT_TRUE(find(r, "23b").gating);
  // (20a) with c1 = 1: (0.1 - 1.5)(4 - 1 - 1) = -2.8 against 10 (1.5 - 0.1)^2 = 19.6: the full
  // form fails for m_T = 1.5 (not << 1) but is informational only.
  EXPECT_NEAR(find(r, "20a").lhs, -2.8, 1e-12);
  EXPECT_NEAR(find(r, "20a").rhs, 19.6, 1e-12);
  EXPECT_FALSE(find(r, "20a").holds);
  EXPECT_FALSE(find(r, "20a").gating);
  // (23c): |delta_dot|^2 / theta_dot^2 < kv/(2 km^2) = 10/200 = 0.05.
  EXPECT_NEAR(find(r, "23c").margin, 0.05, 1e-15);
  EXPECT_TRUE(find(r, "23c").holds);
  EXPECT_FALSE(find(r, "23c").gating);
  EXPECT_TRUE(find(r, "positive").holds);
  EXPECT_NEAR(find(r, "positive").lhs, 0.1, 1e-15);  // R is the smallest
}

TEST(StabilityReport, ExperimentGainsPass) {
  // kp .2, km 20, kv 1, alpha 1, kI 10, R .03, m_T 1.5 g, sigma_min .2.
  const Gains g{.kp = 0.2, .km = 20.0, .kv = 1.0, .alpha = 1.0, .ki = 10.0};
  ModelParams m;
  m.r = 0.03;
  m.mass_kg = 1.5e-3;
  const StabilityReport r = stability_report(g, m, 0.2, 0.1);
  EXPECT_TRUE(r.ok);
  // (23a): km R = 0.6: 1 - 4 + 1 + 5/3 = -1/3; interval 2 +- sqrt(3 - 5/3) = 2 +- sqrt(4/3).
  EXPECT_NEAR(find(r, "23a").margin, 1.0 / 3.0, 1e-12);
  EXPECT_NEAR(r.alpha_min, 2.0 - std::sqrt(4.0 / 3.0), 1e-12);
  EXPECT_NEAR(r.alpha_max, 2.0 + std::sqrt(4.0 / 3.0), 1e-12);
  // (23b): 0.04/(2 * 1 * 0.008) + 0.1/0.04 = 2.5 + 2.5 = 5 < 10.
  EXPECT_NEAR(find(r, "23b").rhs, 5.0, 1e-12);
  EXPECT_NEAR(find(r, "23b").margin, 5.0, 1e-12);
  // (20a): (0.03 - 0.0015)(2) = 0.057 > 20 (0.0015 - 0.05)^2 = 0.047045.
  EXPECT_NEAR(find(r, "20a").lhs, 0.057, 1e-12);
  EXPECT_NEAR(find(r, "20a").rhs, 0.047045, 1e-12);
  EXPECT_TRUE(find(r, "20a").holds);
  // (23c): 1/(2 * 400) = 0.00125.
  EXPECT_NEAR(find(r, "23c").margin, 0.00125, 1e-15);
}

TEST(StabilityReport, PresetsPass) {
  for (const char* name : {"paper-sim", "fma-1", "fma-2"}) {
    const Preset p = *find_preset(name);
    EXPECT_TRUE(stability_report(p.gains, p.model, p.sigma_min, p.sigma_dot_max).ok) << name;
  }
}

TEST(StabilityReport, SmallDampingFailsForEveryAlpha) {
  // km R = 0.3 <= 1/3: min over alpha of alpha^2 - 4 alpha + 1 is -3 (alpha = 2), and
  // -3 + 1/0.3 = 1/3 > 0, so (23a) fails whatever alpha.
  ModelParams m;
  m.r = 0.03;
  for (double alpha : {0.1, 0.5, 1.0, 2.0, 3.0, 3.9}) {
    const Gains g{.kp = 0.2, .km = 10.0, .kv = 10.0, .alpha = alpha, .ki = 100.0};
    const StabilityReport r = stability_report(g, m, 0.3, 0.1);
    EXPECT_FALSE(find(r, "23a").holds) << alpha;
    EXPECT_FALSE(r.ok);
    EXPECT_FALSE(r.alpha_interval_exists);
    EXPECT_TRUE(std::isnan(r.alpha_min));
  }
  // At alpha = 2 the margin is exactly -(1/3).
  const StabilityReport r =
      stability_report(Gains{.kp = 0.2, .km = 10.0, .kv = 10.0, .alpha = 2.0, .ki = 100.0}, m, 0.3, 0.1);
  EXPECT_NEAR(find(r, "23a").margin, -1.0 / 3.0, 1e-12);
  // km R exactly 1/3: the minimum is 0, not < 0; no interval.
  m.r = 1.0 / 30.0;
  EXPECT_FALSE(stability_report(Gains{.kp = 0.2, .km = 10.0, .kv = 10.0, .alpha = 2.0, .ki = 100.0}, m, 0.3, 0.1)
                   .alpha_interval_exists);
}

TEST(StabilityReport, AlphaOutsideTheIntervalFails) {
  // km R = 1: interval (2 - sqrt2, 2 + sqrt2) = (0.586, 3.414); alpha = 0.5 gives
  // 0.25 - 2 + 1 + 1 = 0.25 > 0.
  ModelParams m;
  m.r = 0.1;
  const StabilityReport r =
      stability_report(Gains{.kp = 0.2, .km = 10.0, .kv = 10.0, .alpha = 0.5, .ki = 5.0}, m, 0.3, 0.1);
  EXPECT_NEAR(find(r, "23a").margin, -0.25, 1e-12);
  EXPECT_FALSE(r.ok);
  EXPECT_TRUE(r.alpha_interval_exists);
}

TEST(StabilityReport, SmallIntegralGainFails) {
  // Paper-sim values with kI = 1 < 32/27.
  ModelParams m;
  m.r = 0.1;
  const StabilityReport r =
      stability_report(Gains{.kp = 0.2, .km = 10.0, .kv = 10.0, .alpha = 1.0, .ki = 1.0}, m, 0.3, 0.1);
  EXPECT_FALSE(find(r, "23b").holds);
  EXPECT_NEAR(find(r, "23b").margin, 1.0 - 32.0 / 27.0, 1e-12);
  EXPECT_FALSE(r.ok);
}

TEST(StabilityReport, NonPositiveOrNonFiniteGainsFail) {
  ModelParams m;
  m.r = 0.1;
  Gains g{.kp = 0.2, .km = 10.0, .kv = -1.0, .alpha = 1.0, .ki = 5.0};
  StabilityReport r = stability_report(g, m, 0.3, 0.1);
  EXPECT_FALSE(find(r, "positive").holds);
  EXPECT_NE(find(r, "positive").note.find("kv"), std::string::npos);
  EXPECT_FALSE(r.ok);
  g.kv = 10.0;
  g.kp = std::numeric_limits<double>::quiet_NaN();
  r = stability_report(g, m, 0.3, 0.1);
  EXPECT_FALSE(find(r, "positive").holds);
  EXPECT_FALSE(r.ok);
  g.kp = 0.2;
  g.ki = std::numeric_limits<double>::infinity();
  r = stability_report(g, m, 0.3, 0.1);
  EXPECT_FALSE(find(r, "positive").holds);
  EXPECT_FALSE(r.ok);
  g.ki = 5.0;
  EXPECT_FALSE(stability_report(g, m, 0.0, 0.1).ok);  // sigma_min must be positive
}

}  // namespace
}  // namespace softarm::control
