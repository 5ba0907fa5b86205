// The lab without the lab (SPEC §8, "an end-to-end test closes the loop through the real
// drivers with emulators backed by the simulated plant"): a SimPlant of a preset stepped in real
// time on its own thread, a Modbus TCP emulator whose writes are the chamber pressures it applies,
// and an NDI (pseudo-terminal) or OpenIGTLink emulator that reports its true tip poses in the
// tracker's frame. lab_config() points the real drivers at them, so `--plant hardware` (or
// make_hardware_plant()) runs the same code as in the lab.
//
// Physics thread: 1 ms steps on absolute deadlines. Each step applies, per chamber, the newest
// register value the Modbus emulator received (kpa_from_raw of its channel; 0 kPa before any
// write) through the preset's regulator model, then publishes every FMA's noise-free tip pose.
// A step that wakes late advances the physics by the periods it missed (up to kMaxCatchUp), so
// sim time stays wall time on a loaded machine; such steps are counted (late_steps()).
//
// The Modbus emulator has the module watchdog of a real output module (kWatchdogRegister...):
// when writes stop, a crashed server's included, it vents the chambers by itself.
//
// Tracker frame: the emulators report p_tracker_mm = 1000 R^T (p_base - t) and
// R_tool = R^T R_tip tool_to_tip[i]^-1 for the calibration (R, t, tool_to_tip), the inverse of
// what HardwarePlant applies, so the drivers' base-frame poses are the plant's own.
//
// Threads: the pose sources run on the tracker emulator's thread and the write callback on the
// Modbus emulator's; both meet the physics thread at a mutex held for a copy, or an atomic (this
// is the plant's side, not the control loop's). Observers and fault injection are thread-safe;
// start() and stop() belong to the lab's owner.
#pragma once

#include <array>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <memory>
#include <mutex>
#include <random>
#include <span>
#include <string>
#include <thread>
#include <vector>

#include "control/params.hpp"
#include "control/types.hpp"
#include "hardware/igtl_emulator.hpp"
#include "hardware/lab_config.hpp"
#include "hardware/modbus_emulator.hpp"
#include "hardware/modbus_output.hpp"
#include "hardware/ndi_emulator.hpp"
#include "hardware/sim_plant.hpp"

namespace softarm::hardware {

struct EmulatedLabOptions {
  std::string preset = "fma-1";             // control::find_preset name (its plant is simulated)
  TrackerKind tracker = TrackerKind::kNdi;  // which emulator stands in for the tracker
  // Pressure outputs; empty: FMA j chamber k at register 3 j + k, raw 0..4095 = 0..p_max_kpa of
  // the preset (ADAM-6224-like, HARDWARE.md).
  std::vector<ModbusChannel> channels{};
  int modbus_port = 0;        // 127.0.0.1 port of the Modbus emulator; 0: any free
  Calibration calibration{};  // tracker frame the emulator reports in
  // OpenIGTLink transform names, FMA order (at least one per FMA; names beyond the FMAs are
  // configured but never sent, as PLUS does for a tool it cannot see). Empty: "Tip1ToTracker",
  // "Tip2ToTracker", ... one per FMA.
  std::vector<std::string> igtl_tools{};
  double position_noise_mm = 0.0;  // Gaussian, per axis, on every reported position
  unsigned seed = 1;               // of that noise
};

class EmulatedLab {
 public:
  static constexpr std::chrono::milliseconds kPeriod{1};  // physics step
  static constexpr int kMaxCatchUp = 50;                  // periods one late step may advance at most
  // The emulated module's own watchdog (GUESS, like a fieldbus coupler's): the timeout register
  // counts in 100 ms, the safe values follow the outputs' layout; lab_config() arms it for 200 ms.
  static constexpr int kWatchdogRegister = 0x1000;
  static constexpr int kWatchdogUnitMs = 100;
  static constexpr int kSafeValuesRegister = 0x1100;
  static constexpr std::chrono::milliseconds kModuleWatchdogTimeout{200};

  // Not real-time: builds the plant and the emulators (not started). Throws std::invalid_argument
  // for an unknown preset, unusable channels (an (fma, chamber) out of range or repeated, a
  // repeated address, raw_min == raw_max, p_max <= p_min), too few IGTL names, a calibration
  // rotation that is not a rotation, or negative noise; std::system_error if no pseudo-terminal
  // can be made (NDI).
  explicit EmulatedLab(EmulatedLabOptions options);
  ~EmulatedLab();
  EmulatedLab(const EmulatedLab&) = delete;
  EmulatedLab& operator=(const EmulatedLab&) = delete;

  // Starts the physics thread and the servers; the plant starts at rest with vented chambers.
  // Throws std::runtime_error if a server cannot listen (e.g. modbus_port is taken), and
  // std::logic_error on a second call (a lab runs once).
  void start();
  // Stops the servers, then the physics thread. Idempotent; the destructor calls it.
  void stop() noexcept;

  // After start(): a complete lab configuration for the real drivers: the NDI emulator's
  // pseudo-terminal (soft reset, since a pty carries no break) or the OpenIGTLink emulator's
  // 127.0.0.1 port and names; the Modbus emulator's port and channels, and its module watchdog
  // (200 ms); the calibration; the preset's pressure range as safety limits. Timeouts leave room
  // for a loaded machine. Throws std::logic_error before start().
  LabConfig lab_config() const;

  // Fault injection and observation. ndi() / igtl(): null unless that is the tracker; ndi() is
  // null after stop() too (stop() closes the pseudo-terminal).
  NdiEmulator* ndi() noexcept { return ndi_.get(); }
  IgtlEmulator* igtl() noexcept { return igtl_.get(); }
  ModbusEmulator& modbus() noexcept { return *modbus_; }

  // Noise-free tip of the last FMA / pose of FMA `fma` (base frame), as of the last step.
  control::Vec3 true_tip() const;
  control::Pose true_pose(int fma) const;
  // The chamber pressures (kPa) the last step gave the regulator model of FMA `fma`: the Modbus
  // registers converted back.
  std::array<double, control::kChambers> applied_kpa(int fma) const;
  // What the regulator model made of them: the chambers' actual pressures (kPa).
  std::array<double, control::kChambers> chamber_kpa(int fma) const;
  // Constant force on the last FMA's tip (base frame, N) from the next step on; zero removes it.
  void set_tip_force(const control::Vec3& force_n);

  double sim_time_s() const;  // the plant's clock (0 at start())
  std::uint64_t steps() const noexcept { return steps_.load(std::memory_order_relaxed); }
  std::uint64_t late_steps() const noexcept { return late_steps_.load(std::memory_order_relaxed); }

  const control::Preset& preset() const noexcept { return preset_; }
  const std::vector<ModbusChannel>& channels() const noexcept { return channels_; }

 private:
  // What the physics thread publishes each step (mutex_).
  struct State {
    double t_s = 0.0;
    std::array<control::Pose, control::kMaxFmas> pose{};  // [kMaxFmas] true tip poses
    ChamberPressures applied_kpa{};                       // set points from the registers
    ChamberPressures chamber_kpa{};                       // regulator model outputs
  };

  void run() noexcept;
  void publish(const control::Command& applied) noexcept;  // plant_ into state_ (physics thread)
  void on_write(int first_address, std::span<const std::uint16_t> values) noexcept;
  // Tool `tool`'s pose in the tracker frame, noise included (the emulators' threads).
  ToolPose tracker_pose(int tool);

  control::Preset preset_;
  EmulatedLabOptions options_;
  std::vector<ModbusChannel> channels_;
  int first_register_ = 0;
  std::vector<std::string> igtl_names_;
  Eigen::Matrix3d tracker_from_base_ = Eigen::Matrix3d::Identity();  // R^T of the calibration

  std::unique_ptr<SimPlant> plant_;  // physics thread only once started
  // [channels_.size()] newest register value per channel, written by the Modbus emulator
  std::array<std::atomic<std::uint16_t>, control::kMaxFmas * control::kChambers> raw_{};

  mutable std::mutex mutex_;  // state_, force_, rng_
  State state_;
  control::Vec3 force_n_ = control::Vec3::Zero();
  std::atomic<bool> force_changed_{false};
  std::mt19937 rng_;
  std::normal_distribution<double> normal_{0.0, 1.0};

  std::atomic<bool> stop_{false};
  std::atomic<std::uint64_t> steps_{0};
  std::atomic<std::uint64_t> late_steps_{0};
  bool started_ = false;
  bool running_ = false;
  std::thread thread_;

  // Last: destroyed first, while the state their callbacks read still exists.
  std::unique_ptr<ModbusEmulator> modbus_;
  std::unique_ptr<NdiEmulator> ndi_;
  std::unique_ptr<IgtlEmulator> igtl_;
};

}  // namespace softarm::hardware
