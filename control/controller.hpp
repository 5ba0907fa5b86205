// The per-FMA control law (15)/(24) with the disturbance estimator (11), and the integral
// observer (12). All update functions are real-time safe: noexcept, no allocation.
#pragma once

#include "control/params.hpp"

namespace softarm::control {

// eq. (15) with G^dagger delta_hat from eq. (11), for one FMA (G = 1_n, G^dagger = 1_n^T / n).
class IdaPbc {
 public:
  IdaPbc() = default;
  IdaPbc(const ModelParams& model, const Gains& gains) noexcept : model_(model), gains_(gains) {}

  void set_gains(const Gains& gains) noexcept { gains_ = gains; }
  void reset(double delta_hat = 0.0) noexcept { delta_hat_ = delta_hat; }

  // eq. (11): G^dagger delta_hat' = -alpha (k theta/n + R theta'/n - u + G^dagger delta_hat),
  // with u the input that actually acted over the last period (after saturation), which keeps
  // the estimate honest while the actuator saturates. Explicit Euler over period_s.
  void update_estimate(double theta_rad, double theta_dot_rad_s, double u_applied, double period_s) noexcept;

  // eq. (15): u = k/n theta - kp (theta - theta_hat) - kv/km theta' + G^dagger delta_hat.
  double input(double theta_rad, double theta_dot_rad_s, double theta_hat_rad) const noexcept;

  double delta_hat() const noexcept { return delta_hat_; }

 private:
  ModelParams model_{};
  Gains gains_{};
  double delta_hat_ = 0.0;
};

// eq. (12): theta_hat' = kI (x* - x). With anti-windup on (ours, SPEC §4; the paper leaves it to
// future work) the state is clamped to [lo, hi] and frozen while the actuator saturates in the
// direction the update would push; off, (12) integrates as written, unbounded.
class IntegralObserver {
 public:
  void reset(double value) noexcept { value_ = value; }
  void set_limits(double lo, double hi) noexcept {
    lo_ = lo;
    hi_ = hi;
  }
  // Turned on, a state beyond the limits is clamped into them at once.
  void set_anti_windup(bool on) noexcept;
  bool anti_windup() const noexcept { return anti_windup_; }

  // rate: kI * sign * error (already scaled); saturation: +1/-1 if raising/lowering this
  // variable would push a saturated actuator further, else 0.
  void update(double rate, int saturation, double period_s) noexcept;
  double value() const noexcept { return value_; }

 private:
  double value_ = 0.0;
  double lo_ = -1e9;
  double hi_ = 1e9;
  bool anti_windup_ = true;
};

}  // namespace softarm::control
