// The plant boundary (after ros2_control's hardware interface): read a measurement, write a
// command, each with the measured period; activate / deactivate around a run. Plants are not
// copyable. read() and write() are real-time safe: noexcept, no allocation, no blocking.
#pragma once

#include <chrono>
#include <string>

#include "control/types.hpp"

namespace softarm::hardware {

using Seconds = std::chrono::duration<double>;

enum class PlantStatus { kOk, kStale, kFault };

class Plant {
 public:
  Plant() = default;
  Plant(const Plant&) = delete;
  Plant& operator=(const Plant&) = delete;
  virtual ~Plant() = default;

  // Not real-time: connect, allocate, start streaming. Throws on failure.
  virtual void activate() = 0;
  // Not real-time: vent, stop streaming, disconnect. Never throws.
  virtual void deactivate() noexcept = 0;

  // Real-time: the newest measurement at time `now` (plant clock).
  virtual PlantStatus read(Seconds now, Seconds period, control::Measurement& out) noexcept = 0;
  // Real-time: apply the command for the coming period. A simulated plant advances its physics
  // by `period` here.
  virtual PlantStatus write(Seconds now, Seconds period, const control::Command& cmd) noexcept = 0;

  virtual std::string name() const = 0;
};

}  // namespace softarm::hardware
