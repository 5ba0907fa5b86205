#include "control/types.hpp"

namespace softarm::control {

const char* to_string(Mode mode) noexcept {
  switch (mode) {
    case Mode::kIdle: return "idle";
    case Mode::kRunning: return "running";
    case Mode::kEstop: return "estop";
    case Mode::kFault: return "fault";
  }
  return "idle";
}

const char* to_string(EstimatorKind kind) noexcept {
  return kind == EstimatorKind::kRbfnn ? "rbfnn" : "integral";
}

}  // namespace softarm::control
