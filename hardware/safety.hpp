// Safety below the controller (SPEC §8), for every plant: a Plant that wraps the real one, so no
// gain, estimator or API call can get around it.
//
// - Chamber pressures are clamped to [0, p_max_kpa] per chamber, and rises are slew-limited;
//   falls are not (venting is always allowed at once).
// - No fresh tracker frame for hold_after_s: read() marks the measurement `hold` (the regulator
//   freezes its estimators and integrators) and write() holds the last applied pressures (falls
//   still pass). The hold ends when the frame age is back under 80 % of hold_after_s.
// - No fresh frame for fault_after_s, a fault from the plant's read (tracker failed, sim
//   divergence), an actuator error from its write, or a non-finite pressure: a latched fault;
//   every chamber is vented and read()/write() return kFault until reset_fault().
// Every real-time call is noexcept and allocation-free.
#pragma once

#include <array>
#include <atomic>
#include <cstdint>
#include <memory>

#include "control/params.hpp"
#include "control/types.hpp"
#include "hardware/plant.hpp"

namespace softarm::hardware {

struct SafetyLimits {
  // Per FMA and chamber; the default is no tighter than any preset's regulator range.
  std::array<std::array<double, control::kChambers>, control::kMaxFmas> p_max_kpa{
      {{250.0, 250.0, 250.0}, {250.0, 250.0, 250.0}}};
  double slew_kpa_per_s = 5000.0;  // rises only; above the regulators' own 3000 kPa/s
  double hold_after_s = 0.1;       // stale tracker: hold pressures, freeze integrators
  double fault_after_s = 0.5;      // lost tracker: vent and fault
};

// The limits a preset implies: every chamber at most the preset's p_max_kpa. What the loop uses
// without a lab.json `safety` section, and what a partial section starts from.
SafetyLimits default_safety(const control::Preset& preset);

enum class SafetyState : std::uint8_t { kOk, kHold, kFault };

enum class FaultCode : std::uint8_t {
  kNone = 0,
  kPlant = 1,        // the plant's read failed (tracker driver failed, sim divergence)
  kTrackerLost = 2,  // no fresh frame for fault_after_s
  kActuator = 3,     // the pressure outputs reported an error
  kNonFinite = 4,    // a non-finite pressure came from the controller
};

const char* to_string(SafetyState state) noexcept;
const char* to_string(FaultCode code) noexcept;
// A sentence for the fault event: what happened and what the server did.
const char* describe(FaultCode code) noexcept;

class SafePlant final : public Plant {
 public:
  // Throws std::invalid_argument for a null plant or limits that are not positive and ordered.
  SafePlant(std::unique_ptr<Plant> inner, const SafetyLimits& limits);

  void activate() override;
  void deactivate() noexcept override;
  PlantStatus read(Seconds now, Seconds period, control::Measurement& out) noexcept override;
  PlantStatus write(Seconds now, Seconds period, const control::Command& cmd) noexcept override;
  std::string name() const override { return inner_->name(); }

  // Real-time: clears a latched fault (e-stop reset); pressures start again from 0.
  void reset_fault() noexcept;

  // Real-time, any thread.
  SafetyState state() const noexcept { return state_.load(std::memory_order_relaxed); }
  FaultCode fault() const noexcept { return fault_.load(std::memory_order_relaxed); }

  Plant& inner() noexcept { return *inner_; }
  const SafetyLimits& limits() const noexcept { return limits_; }
  // The pressures last passed to the plant (after limits), per FMA and chamber.
  const control::Command& applied() const noexcept { return applied_; }

 private:
  void latch(FaultCode code) noexcept;
  void vent(Seconds now, Seconds period) noexcept;

  std::unique_ptr<Plant> inner_;
  SafetyLimits limits_;
  std::atomic<SafetyState> state_{SafetyState::kOk};
  std::atomic<FaultCode> fault_{FaultCode::kNone};
  control::Command applied_{};
};

}  // namespace softarm::hardware
