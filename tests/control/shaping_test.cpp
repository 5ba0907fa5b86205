// control::ReferenceShaper, the prefilter of reference shaping (issue 11, 2c): its bounds hold,
// it lands on the goal exactly and never passes it, a path within the bounds is followed with no
// lag, and a new goal while it moves does not jump. Expected values are worked out by hand from
// the bounds (a trapezoidal velocity profile for a step from rest).
#include "control/shaping.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include "../allocation_counter.hpp"

namespace softarm::control {
namespace {

constexpr double kDt = 0.001;
constexpr ShapingLimits kLimits{.speed_m_s = 0.01, .accel_m_s2 = 0.02};

// The fig4b path (README): x = 9 mm + 3 mm sin(2 pi t / 10 s), z held at 4 mm.
Vec3 sine_goal(double t_s) { return Vec3(0.009 + 0.003 * std::sin(2.0 * std::numbers::pi * t_s / 10.0), 0.0, 0.004); }

TEST(ReferenceShaper, StepRespectsBothBoundsAndLandsOnTheGoalExactly) {
  ReferenceShaper shaper;
  shaper.set_limits(kLimits);
  shaper.reset(Vec3::Zero());
  const Vec3 goal(0.011, 0.0, 0.0);  // the 11 mm step in x
  shaper.set_goal(goal);
  Vec3 previous_velocity = Vec3::Zero();
  double arrived_s = -1.0;
  double farthest_m = 0.0;
  for (int tick = 1; tick <= 4000; ++tick) {
    shaper.advance(kDt);
    const Vec3& v = shaper.velocity_m_s();
    ASSERT_LE(v.norm(), kLimits.speed_m_s * (1.0 + 1e-12)) << "tick " << tick;
    ASSERT_LE((v - previous_velocity).norm() / kDt, kLimits.accel_m_s2 * (1.0 + 1e-9)) << "tick " << tick;
    previous_velocity = v;
    farthest_m = std::max(farthest_m, shaper.reference_m().x());
    EXPECT_DOUBLE_EQ(shaper.reference_m().y(), 0.0);
    if (arrived_s < 0.0 && shaper.reference_m() == goal) arrived_s = tick * kDt;
  }
  EXPECT_EQ(shaper.reference_m(), goal) << "on the goal exactly, and it stays there";
  EXPECT_TRUE(shaper.at_goal());
  EXPECT_LE(farthest_m, goal.x() + 1e-15) << "never beyond the goal (rounding aside)";
  // Trapezoid: 0.5 s to 10 mm/s (2.5 mm), 0.6 s at 10 mm/s (6 mm), 0.5 s braking (2.5 mm).
  EXPECT_NEAR(arrived_s, 1.6, 0.01);
}

TEST(ReferenceShaper, ShortStepIsATriangle) {
  ReferenceShaper shaper;
  shaper.set_limits(kLimits);
  shaper.reset(Vec3::Zero());
  shaper.set_goal(Vec3(0.0, 0.0, 0.001));  // 1 mm: never reaches the speed bound
  double peak_m_s = 0.0;
  int ticks = 0;
  while (!shaper.at_goal() && ticks < 5000) {
    shaper.advance(kDt);
    peak_m_s = std::max(peak_m_s, shaper.velocity_m_s().norm());
    ++ticks;
  }
  // Accelerate over half the way, brake over the other: 2 sqrt(d / a) = 0.447 s, peak sqrt(a d).
  EXPECT_NEAR(ticks * kDt, 2.0 * std::sqrt(0.001 / kLimits.accel_m_s2), 0.005);
  EXPECT_NEAR(peak_m_s, std::sqrt(kLimits.accel_m_s2 * 0.001), 2e-4);
}

TEST(ReferenceShaper, FollowsAPathWithinTheBoundsWithNoLag) {
  // fig4b's sine needs 1.9 mm/s and 1.2 mm/s^2: well within the bounds. It starts at its
  // centre at full speed, so the reference, at rest there, catches up first: 1.9 mm/s at
  // 20 mm/s^2 takes 0.1 s and leaves it ~0.1 mm behind, made up within a few tenths of a second.
  ReferenceShaper shaper;
  shaper.set_limits(kLimits);
  shaper.reset(sine_goal(0.0));
  double worst_start_m = 0.0;
  double worst_m = 0.0;
  double caught_up_s = -1.0;
  for (int tick = 1; tick <= 40000; ++tick) {
    shaper.set_goal(sine_goal(tick * kDt));
    shaper.advance(kDt);
    const double off_m = (shaper.reference_m() - sine_goal(tick * kDt)).norm();
    if (tick * kDt < 1.0)
      worst_start_m = std::max(worst_start_m, off_m);
    else
      worst_m = std::max(worst_m, off_m);
    if (caught_up_s < 0.0 && off_m == 0.0) caught_up_s = tick * kDt;
  }
  EXPECT_LT(worst_start_m, 0.15e-3);
  EXPECT_GT(caught_up_s, 0.1);
  EXPECT_LT(caught_up_s, 0.5);
  EXPECT_LT(worst_m, 1e-15) << "from then on the reference is the path, tick by tick";
}

TEST(ReferenceShaper, APointGoalWhileAPathRunsDoesNotJump) {
  ReferenceShaper shaper;
  shaper.set_limits(kLimits);
  shaper.reset(sine_goal(0.0));
  int tick = 1;
  for (; tick <= 2000; ++tick) {  // 2 s in: moving at 1.2 mm/s along x
    shaper.set_goal(sine_goal(tick * kDt));
    shaper.advance(kDt);
  }
  const Vec3 moving = shaper.velocity_m_s();
  ASSERT_GT(moving.x(), 5e-4);
  // A point behind the motion: the reference brakes, turns and goes there, continuously.
  const Vec3 point(0.006, 0.0, 0.004);
  shaper.set_goal(point);
  Vec3 previous = shaper.reference_m();
  Vec3 previous_velocity = moving;
  for (int i = 0; i < 4000; ++i) {
    shaper.advance(kDt);
    ASSERT_LE((shaper.velocity_m_s() - previous_velocity).norm(), kLimits.accel_m_s2 * kDt * (1.0 + 1e-9)) << i;
    ASSERT_LE((shaper.reference_m() - previous).norm(), kLimits.speed_m_s * kDt * (1.0 + 1e-9)) << i;
    previous = shaper.reference_m();
    previous_velocity = shaper.velocity_m_s();
  }
  EXPECT_EQ(shaper.reference_m(), point);
}

TEST(ReferenceShaper, JumpAndUnshapedAxesGoToTheGoalAtOnce) {
  ReferenceShaper shaper;
  shaper.set_limits(kLimits);
  shaper.set_shaped_axes({true, false, true});  // fma-1: y follows the model
  shaper.reset(Vec3::Zero());
  const Vec3 goal(0.005, 0.003, 0.002);
  shaper.set_goal(goal);
  shaper.advance(kDt);
  EXPECT_EQ(shaper.reference_m().y(), goal.y()) << "an unshaped coordinate takes the goal's value";
  EXPECT_LT(shaper.reference_m().x(), 1e-6);
  EXPECT_LT(std::hypot(shaper.velocity_m_s().x(), shaper.velocity_m_s().z()), kLimits.accel_m_s2 * kDt * (1.0 + 1e-9));
  shaper.jump();
  EXPECT_EQ(shaper.reference_m(), goal);
  EXPECT_EQ(shaper.velocity_m_s(), Vec3::Zero());
  shaper.advance(kDt);
  EXPECT_EQ(shaper.reference_m(), goal);
}

TEST(ReferenceShaper, RefusesBadBoundsAndNeverAllocates) {
  ReferenceShaper shaper;
  shaper.set_limits(kLimits);
  shaper.set_limits(ShapingLimits{.speed_m_s = -1.0, .accel_m_s2 = std::nan("")});
  EXPECT_EQ(shaper.limits().speed_m_s, kLimits.speed_m_s);
  EXPECT_EQ(shaper.limits().accel_m_s2, kLimits.accel_m_s2);
  shaper.reset(Vec3::Zero());
  const long before = softarm::testing::t_allocations;
  for (int tick = 1; tick <= 3000; ++tick) {
    shaper.set_goal(tick < 1000 ? sine_goal(tick * kDt) : Vec3(0.01, 0.0, 0.0));
    shaper.advance(kDt);
  }
  EXPECT_EQ(softarm::testing::t_allocations, before);
}

}  // namespace
}  // namespace softarm::control
