#include "hardware/safety.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace softarm::hardware {

SafetyLimits default_safety(const control::Preset& preset) {
  SafetyLimits limits;
  // paper-sim has no chambers (p_max 0): its limits are never reached.
  const double p_max = preset.limits.p_max_kpa > 0.0 ? preset.limits.p_max_kpa : limits.p_max_kpa[0][0];
  for (auto& fma : limits.p_max_kpa) fma.fill(p_max);
  return limits;
}

const char* to_string(SafetyState state) noexcept {
  switch (state) {
    case SafetyState::kOk: return "ok";
    case SafetyState::kHold: return "hold";
    case SafetyState::kFault: return "fault";
  }
  return "unknown";
}

const char* to_string(FaultCode code) noexcept {
  switch (code) {
    case FaultCode::kNone: return "none";
    case FaultCode::kPlant: return "plant";
    case FaultCode::kTrackerLost: return "tracker_lost";
    case FaultCode::kActuator: return "actuator";
    case FaultCode::kNonFinite: return "non_finite";
  }
  return "unknown";
}

const char* describe(FaultCode code) noexcept {
  switch (code) {
    case FaultCode::kNone: return "no fault";
    case FaultCode::kPlant: return "the plant failed (tracker driver or simulation); chambers vented";
    case FaultCode::kTrackerLost: return "no fresh tracker frame for too long; chambers vented";
    case FaultCode::kActuator: return "the pressure outputs reported an error; chambers vented";
    case FaultCode::kNonFinite: return "the controller produced a non-finite pressure; chambers vented";
  }
  return "unknown fault";
}

SafePlant::SafePlant(std::unique_ptr<Plant> inner, const SafetyLimits& limits)
    : inner_(std::move(inner)), limits_(limits) {
  if (!inner_) throw std::invalid_argument("safety: no plant");
  for (const auto& fma : limits_.p_max_kpa)
    for (const double p : fma)
      if (!(p > 0.0) || !std::isfinite(p)) throw std::invalid_argument("safety: p_max_kpa must be positive");
  if (!(limits_.slew_kpa_per_s > 0.0)) throw std::invalid_argument("safety: slew_kpa_per_s must be positive");
  if (!(limits_.hold_after_s > 0.0) || !(limits_.fault_after_s > limits_.hold_after_s) ||
      !std::isfinite(limits_.fault_after_s))
    throw std::invalid_argument("safety: need 0 < hold_after_s < fault_after_s");
}

void SafePlant::activate() {
  inner_->activate();
  reset_fault();
}

void SafePlant::deactivate() noexcept { inner_->deactivate(); }

void SafePlant::latch(FaultCode code) noexcept {
  if (state_.load(std::memory_order_relaxed) == SafetyState::kFault) return;
  fault_.store(code, std::memory_order_relaxed);
  state_.store(SafetyState::kFault, std::memory_order_relaxed);
}

void SafePlant::reset_fault() noexcept {
  applied_ = control::Command{};
  fault_.store(FaultCode::kNone, std::memory_order_relaxed);
  state_.store(SafetyState::kOk, std::memory_order_relaxed);
}

PlantStatus SafePlant::read(Seconds now, Seconds period, control::Measurement& out) noexcept {
  const PlantStatus status = inner_->read(now, period, out);
  out.hold = false;
  if (state_.load(std::memory_order_relaxed) == SafetyState::kFault) return PlantStatus::kFault;
  if (status == PlantStatus::kFault) {
    latch(FaultCode::kPlant);
    return PlantStatus::kFault;
  }
  if (out.frame_age_s > limits_.fault_after_s) {
    latch(FaultCode::kTrackerLost);
    return PlantStatus::kFault;
  }
  // Hysteresis: a hold ends below 80 % of hold_after_s, so a frame age hovering at the threshold
  // does not flood the loop's event ring with hold / hold-ended pairs.
  const bool holding = state_.load(std::memory_order_relaxed) == SafetyState::kHold;
  const double threshold_s = holding ? 0.8 * limits_.hold_after_s : limits_.hold_after_s;
  const bool stale = status == PlantStatus::kStale || out.frame_age_s > threshold_s;
  state_.store(stale ? SafetyState::kHold : SafetyState::kOk, std::memory_order_relaxed);
  out.hold = stale;
  return stale ? PlantStatus::kStale : PlantStatus::kOk;
}

void SafePlant::vent(Seconds now, Seconds period) noexcept {
  control::Command zero{};
  zero.fmas = applied_.fmas;
  applied_ = zero;
  inner_->write(now, period, zero);
}

PlantStatus SafePlant::write(Seconds now, Seconds period, const control::Command& cmd) noexcept {
  applied_.fmas = std::clamp(cmd.fmas, 1, control::kMaxFmas);
  const SafetyState state = state_.load(std::memory_order_relaxed);
  if (state == SafetyState::kFault) {
    vent(now, period);
    return PlantStatus::kFault;
  }
  {
    // Holding (stale tracker) keeps the pressures, but a fall (e-stop, vent) always goes through.
    const double dt = period.count() > 0.0 && std::isfinite(period.count()) ? period.count() : 0.0;
    const double rise = state == SafetyState::kOk ? limits_.slew_kpa_per_s * dt : 0.0;
    for (int j = 0; j < applied_.fmas; ++j) {
      control::FmaCommand& a = applied_.fma[j];
      const control::FmaCommand& c = cmd.fma[j];
      a.u = c.u;
      a.phi_rad = c.phi_rad;
      a.saturated = c.saturated;
      for (int k = 0; k < control::kChambers; ++k) {
        const double wanted = c.pressure_kpa[k];
        if (!std::isfinite(wanted)) {
          latch(FaultCode::kNonFinite);
          vent(now, period);
          return PlantStatus::kFault;
        }
        const double limited = std::clamp(wanted, 0.0, limits_.p_max_kpa[j][k]);
        a.pressure_kpa[k] = std::min(limited, a.pressure_kpa[k] + rise);
      }
    }
  }
  const PlantStatus status = inner_->write(now, period, applied_);
  if (status == PlantStatus::kFault) {
    // The plant reports its own actuator error and has vented already; the next writes vent.
    latch(FaultCode::kActuator);
    applied_ = control::Command{};
    applied_.fmas = std::clamp(cmd.fmas, 1, control::kMaxFmas);
    return PlantStatus::kFault;
  }
  return status;
}

}  // namespace softarm::hardware
