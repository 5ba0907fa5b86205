#include "hardware/drivers.hpp"

namespace softarm::hardware {

const char* to_string(ToolStatus status) noexcept {
  switch (status) {
    case ToolStatus::kOk: return "ok";
    case ToolStatus::kMissing: return "missing";
    case ToolStatus::kOutOfVolume: return "out_of_volume";
    case ToolStatus::kDisabled: return "disabled";
  }
  return "unknown";
}

const char* to_string(DeviceHealth health) noexcept {
  switch (health) {
    case DeviceHealth::kStopped: return "stopped";
    case DeviceHealth::kOk: return "ok";
    case DeviceHealth::kRecovering: return "recovering";
    case DeviceHealth::kFailed: return "failed";
  }
  return "unknown";
}

}  // namespace softarm::hardware
