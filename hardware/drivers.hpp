// The two device boundaries behind the hardware plant (SPEC §8): a tracker that streams tool
// poses, and pressure outputs that drive the chamber regulators. Each driver runs its own I/O
// thread; the control loop only ever touches the real-time calls below (noexcept, no allocation,
// no blocking), which hand data across through lock-free slots (rt/handoff.hpp).
//
// Not copyable, like every hardware object (Device). start() and stop() are not real-time.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <mutex>
#include <stdexcept>
#include <string>

#include "control/params.hpp"

namespace softarm::hardware {

using SteadyClock = std::chrono::steady_clock;

// Thrown by start() (and configuration) when a device cannot be brought up; the message says
// what failed and how (e.g. "NDI: INIT: replied ERROR0E (not initialised)").
class DeviceError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// ---------------------------------------------------------------------------------------------
// Tracker

inline constexpr int kMaxTools = 4;

enum class ToolStatus : std::uint8_t {
  kOk,           // a valid pose
  kMissing,      // tool not seen this frame (NDI MISSING; OpenIGTLink: no fresh transform)
  kOutOfVolume,  // NDI port status 0x40: pose reported but outside the measurement volume
  kDisabled,     // NDI DISABLED / UNOCCUPIED, or not configured
};

const char* to_string(ToolStatus status) noexcept;

// One tool's pose in the tracker's frame, as the device reports it.
struct ToolPose {
  ToolStatus status = ToolStatus::kMissing;
  Eigen::Vector3d position_mm = Eigen::Vector3d::Zero();
  Eigen::Quaterniond rotation = Eigen::Quaterniond::Identity();  // tool frame in tracker frame
  double rms_mm = 0.0;                                           // NDI fit error; 0 where the protocol has none
};

// One frame: every configured tool, in configuration order (tool i drives FMA i).
struct TrackerFrame {
  std::uint64_t sequence = 0;          // counts frames published by the driver, from 1
  SteadyClock::time_point received{};  // when the driver got the reply / message
  std::uint32_t device_frame = 0;      // the device's own frame number (0 if it has none)
  int tools = 0;
  std::array<ToolPose, kMaxTools> tool{};
};

enum class DeviceHealth : std::uint8_t {
  kStopped,     // before start() / after stop()
  kOk,          // streaming / writing
  kRecovering,  // a transient error; the driver is retrying or reconnecting
  kFailed,      // gave up (e.g. reconnect disabled); needs stop() + start()
};

const char* to_string(DeviceHealth health) noexcept;

// Counters a driver keeps for /metrics and tests; every field is monotonic.
struct DeviceCounters {
  std::atomic<std::uint64_t> frames{0};         // frames published / writes completed
  std::atomic<std::uint64_t> crc_errors{0};     // replies with a bad CRC (NDI)
  std::atomic<std::uint64_t> timeouts{0};       // replies that did not arrive in time
  std::atomic<std::uint64_t> retries{0};        // commands re-sent after a CRC error or timeout
  std::atomic<std::uint64_t> device_errors{0};  // ERRORxx replies, Modbus exceptions
  std::atomic<std::uint64_t> reconnects{0};     // connections re-established
  std::atomic<std::uint64_t> skipped{0};        // messages skipped (unknown type, garbage bytes)
};

// What every driver reports, for /metrics, the safety layer and tests: its health, its
// counters and its last error in words. The driver's own threads set them; any thread reads.
class Device {
 public:
  Device() = default;
  Device(const Device&) = delete;
  Device& operator=(const Device&) = delete;
  virtual ~Device() = default;

  // Real-time.
  DeviceHealth health() const noexcept { return health_.load(std::memory_order_acquire); }
  const DeviceCounters& counters() const noexcept { return counters_; }
  // Not real-time: the last error, in words ("" if none).
  std::string last_error() const;
  virtual std::string name() const = 0;  // "ndi", "igtl", "modbus"

 protected:
  void set_health(DeviceHealth health) noexcept { health_.store(health, std::memory_order_release); }
  void set_error(std::string text);

  DeviceCounters counters_;

 private:
  std::atomic<DeviceHealth> health_{DeviceHealth::kStopped};
  mutable std::mutex error_mutex_;
  std::string last_error_;
};

// A driver's request to its I/O thread to stop, which the thread can sleep on: request() wakes
// every sleeper at once.
class StopSignal {
 public:
  void reset() noexcept { flag_.store(false, std::memory_order_release); }  // before the thread starts
  void request();
  bool requested() const noexcept { return flag_.load(std::memory_order_acquire); }
  const std::atomic<bool>& flag() const noexcept { return flag_; }  // for loops that poll
  // false if a stop was requested before the deadline (or already).
  bool sleep_until(SteadyClock::time_point deadline);
  bool sleep_for(SteadyClock::duration duration) { return sleep_until(SteadyClock::now() + duration); }

 private:
  std::atomic<bool> flag_{false};
  std::mutex mutex_;
  std::condition_variable wake_;
};

// How every driver paces its reconnects: the first wait is `min`, each failure doubles it up to
// `max`, and a link that works starts again from `min`.
class Backoff {
 public:
  using Duration = std::chrono::milliseconds;
  // What each driver's configuration check asks of its backoff_min and backoff_max.
  static bool valid(Duration min, Duration max) noexcept { return min > Duration(0) && max >= min; }
  // Precondition: valid(min, max) (the drivers check it in their constructors).
  Backoff(Duration min, Duration max) noexcept : min_(min), max_(max), current_(min) {}
  // The wait before the next attempt; the one after it is twice as long (at most max).
  Duration next() noexcept {
    const Duration wait = current_;
    current_ = std::min(current_ * 2, max_);
    return wait;
  }
  void reset() noexcept { current_ = min_; }

 private:
  Duration min_, max_, current_;
};

class Tracker : public Device {
 public:
  // Not real-time: connect, run the start-up sequence, start the I/O thread. Throws DeviceError.
  virtual void start() = 0;
  // Not real-time: stop streaming (NDI: TSTOP:), join the thread, disconnect. Never throws.
  virtual void stop() noexcept = 0;

  // Real-time: the newest frame. false until the first frame arrived.
  virtual bool latest(TrackerFrame& out) noexcept = 0;
};

// ---------------------------------------------------------------------------------------------
// Pressure outputs

// Chamber pressures in kPa, [fma][chamber]; chambers a preset does not have are 0.
using ChamberPressures = std::array<std::array<double, control::kChambers>, control::kMaxFmas>;

class PressureOutput : public Device {
 public:
  // Not real-time: connect, zero every output, start the I/O thread. Throws DeviceError.
  virtual void start() = 0;
  // Not real-time: zero every output, join the thread, disconnect. Never throws.
  virtual void stop() noexcept = 0;

  // Real-time: the pressures to apply next; the I/O thread writes every channel in one request.
  // If set() is not called for the driver's watchdog time, the driver zeroes every output.
  virtual void set(const ChamberPressures& kpa) noexcept = 0;
  // Real-time: zero every output at once (e-stop, fault); later set() calls apply again.
  virtual void vent() noexcept = 0;
  // Real-time: the last read-back (or, without read-back, the last written values); false if
  // none yet.
  virtual bool readback(ChamberPressures& out) noexcept = 0;
  // Real-time: the outputs have failed for good enough to stop (a sustained loss of the device,
  // after the driver's own retries; not one late reply). The plant faults on it.
  virtual bool failed(SteadyClock::time_point now) const noexcept = 0;
};

}  // namespace softarm::hardware
