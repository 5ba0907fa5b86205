#include "hardware/drivers.hpp"

#include <utility>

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

std::string Device::last_error() const {
  std::lock_guard lock(error_mutex_);
  return last_error_;
}

void Device::set_error(std::string text) {
  std::lock_guard lock(error_mutex_);
  last_error_ = std::move(text);
}

void StopSignal::request() {
  {
    std::lock_guard lock(mutex_);  // a sleeper between its check and its wait still sees the flag
    flag_.store(true, std::memory_order_release);
  }
  wake_.notify_all();
}

bool StopSignal::sleep_until(SteadyClock::time_point deadline) {
  std::unique_lock lock(mutex_);
  return !wake_.wait_until(lock, deadline, [this] { return requested(); });
}

}  // namespace softarm::hardware
