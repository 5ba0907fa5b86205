// Reference shaping (issue 11, 2c; ours, not the paper's): a prefilter between the user's target
// and the reference the estimators regulate to, so that a step does not whip a light FMA. The
// reference moves towards the target no faster than a speed bound and with an acceleration no
// larger than an acceleration bound (time-optimal within both, in discrete time, so it stops on
// the target exactly and never passes it). A target that moves within both bounds (a path) is
// followed without lag: the target's own velocity is fed forward.
#pragma once

#include <array>

#include "control/params.hpp"
#include "control/types.hpp"

namespace softarm::control {

class ReferenceShaper {
 public:
  // Real-time safe. Non-positive or non-finite bounds leave the previous ones.
  void set_limits(const ShapingLimits& limits) noexcept;
  // Coordinates not shaped follow the goal at once (those a preset does not regulate).
  void set_shaped_axes(const std::array<bool, 3>& axes) noexcept { axes_ = axes; }
  // At rest at `at_m`, the goal there too.
  void reset(const Vec3& at_m) noexcept;
  // A new goal: the reference moves there from where it is, with the velocity it has.
  void set_goal(const Vec3& goal_m) noexcept { goal_m_ = goal_m; }
  // The reference on the goal at once, moving with it (the switch turned off).
  void jump() noexcept;
  // One tick of period_s: the goal's velocity since the last advance is fed forward unless it is
  // faster than the speed bound (a step, not a motion).
  void advance(double period_s) noexcept;

  const Vec3& reference_m() const noexcept { return reference_m_; }
  const Vec3& velocity_m_s() const noexcept { return velocity_m_s_; }
  const Vec3& goal_m() const noexcept { return goal_m_; }
  const ShapingLimits& limits() const noexcept { return limits_; }
  bool at_goal() const noexcept { return reference_m_ == goal_m_; }

 private:
  ShapingLimits limits_{};
  std::array<bool, 3> axes_{true, true, true};
  Vec3 reference_m_ = Vec3::Zero();
  Vec3 velocity_m_s_ = Vec3::Zero();
  Vec3 goal_m_ = Vec3::Zero();
  Vec3 previous_goal_m_ = Vec3::Zero();
};

}  // namespace softarm::control
