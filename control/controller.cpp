#include "control/controller.hpp"

#include <algorithm>

namespace softarm::control {

void IdaPbc::update_estimate(double theta_rad, double theta_dot_rad_s, double u_applied, double period_s) noexcept {
  const double n = static_cast<double>(model_.n);
  // eq. (11): disturbance estimate from the tip rotation only
  const double rate =
      -gains_.alpha * (model_.k * theta_rad / n + model_.r * theta_dot_rad_s / n - u_applied + delta_hat_);
  delta_hat_ += rate * period_s;
}

double IdaPbc::input(double theta_rad, double theta_dot_rad_s, double theta_hat_rad) const noexcept {
  const double n = static_cast<double>(model_.n);
  // eq. (15): stiffness compensation, proportional action towards theta_hat, damping injection,
  // disturbance compensation
  return model_.k * theta_rad / n - gains_.kp * (theta_rad - theta_hat_rad) - gains_.kv / gains_.km * theta_dot_rad_s +
         delta_hat_;
}

void IntegralObserver::set_anti_windup(bool on) noexcept {
  anti_windup_ = on;
  if (on) value_ = std::clamp(value_, lo_, hi_);
}

void IntegralObserver::update(double rate, int saturation, double period_s) noexcept {
  if (!anti_windup_) {
    value_ += rate * period_s;  // eq. (12) as written
    return;
  }
  // Conditional integration: a saturated actuator cannot follow a growing demand, so the
  // observer waits instead of winding up (the paper leaves anti-windup to future work).
  if (saturation != 0 && rate * saturation > 0.0) return;
  value_ = std::clamp(value_ + rate * period_s, lo_, hi_);
}

}  // namespace softarm::control
