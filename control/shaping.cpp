#include "control/shaping.hpp"

#include <algorithm>
#include <cmath>

namespace softarm::control {

void ReferenceShaper::set_limits(const ShapingLimits& limits) noexcept {
  if (limits.speed_m_s > 0.0 && std::isfinite(limits.speed_m_s)) limits_.speed_m_s = limits.speed_m_s;
  if (limits.accel_m_s2 > 0.0 && std::isfinite(limits.accel_m_s2)) limits_.accel_m_s2 = limits.accel_m_s2;
}

void ReferenceShaper::reset(const Vec3& at_m) noexcept {
  reference_m_ = at_m;
  goal_m_ = at_m;
  previous_goal_m_ = at_m;
  velocity_m_s_.setZero();
}

void ReferenceShaper::jump() noexcept {
  reference_m_ = goal_m_;
  previous_goal_m_ = goal_m_;
  velocity_m_s_.setZero();
}

void ReferenceShaper::advance(double period_s) noexcept {
  if (!(period_s > 0.0) || !goal_m_.allFinite()) return;
  for (int k = 0; k < 3; ++k) {
    if (axes_[k]) continue;
    reference_m_[k] = goal_m_[k];
    velocity_m_s_[k] = 0.0;
  }
  const auto shaped = [&](Vec3 v) {
    for (int k = 0; k < 3; ++k)
      if (!axes_[k]) v[k] = 0.0;
    return v;
  };
  const double a = limits_.accel_m_s2;
  const double step = a * period_s;  // the largest change of velocity in one tick
  Vec3 goal_velocity = shaped((goal_m_ - previous_goal_m_) / period_s);
  previous_goal_m_ = goal_m_;
  // A goal that jumped (a new target) is approached; one that moves within the bound is followed.
  if (!(goal_velocity.norm() <= limits_.speed_m_s)) goal_velocity.setZero();
  // Where the goal was: the reference closes its distance to the goal's past position while it
  // moves with the goal, so a goal followed within the bounds is the reference, tick by tick.
  const Vec3 error = shaped(goal_m_ - goal_velocity * period_s - reference_m_);
  const double distance = error.norm();
  // The fastest approach that can still stop on the goal with deceleration a in whole ticks
  // (from n * a * dt, n ticks of braking cover a * dt^2 * n (n + 1) / 2), and no more than the
  // distance left in this tick.
  const double n = std::sqrt(0.25 + 2.0 * distance / (a * period_s * period_s)) - 0.5;
  const double approach = std::min({limits_.speed_m_s, n * step, distance / period_s});
  Vec3 wanted = goal_velocity;
  if (distance > 0.0) wanted += error * (approach / distance);
  Vec3 change = wanted - velocity_m_s_;
  const double change_norm = change.norm();
  if (change_norm > step) change *= step / change_norm;
  velocity_m_s_ = shaped(velocity_m_s_ + change);
  const Vec3 next = reference_m_ + velocity_m_s_ * period_s;
  // On the goal within rounding, and moving as it does: land on it exactly.
  const Vec3 left = shaped(goal_m_ - next);
  if (left.norm() <= 1e-12 + 1e-9 * distance && (velocity_m_s_ - goal_velocity).norm() <= step) {
    for (int k = 0; k < 3; ++k)
      if (axes_[k]) reference_m_[k] = goal_m_[k];
    velocity_m_s_ = goal_velocity;
    return;
  }
  for (int k = 0; k < 3; ++k)
    if (axes_[k]) reference_m_[k] = next[k];
}

}  // namespace softarm::control
