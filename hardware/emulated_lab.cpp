#include "hardware/emulated_lab.hpp"

#include <pthread.h>

#include <algorithm>
#include <cmath>
#include <optional>
#include <stdexcept>
#include <string>
#include <utility>

#include "control/presets.hpp"

namespace softarm::hardware {
namespace {

control::Preset preset_named(const std::string& name) {
  std::optional<control::Preset> preset = control::find_preset(name);
  if (!preset) throw std::invalid_argument("emulated lab: unknown preset '" + name + "'");
  if (!preset->plant.regulator.enabled) {
    // Without the regulator model the plant takes (u, phi), not chamber pressures.
    throw std::invalid_argument("emulated lab: preset '" + name + "' has no pressure chambers");
  }
  return *preset;
}

std::vector<ModbusChannel> default_channels(const control::Preset& preset) {
  std::vector<ModbusChannel> channels;
  for (int j = 0; j < preset.fmas; ++j) {
    for (int k = 0; k < control::kChambers; ++k) {
      channels.push_back(ModbusChannel{.fma = j,
                                       .chamber = k,
                                       .address = control::kChambers * j + k,
                                       .raw_min = 0,
                                       .raw_max = 4095,
                                       .p_min_kpa = 0.0,
                                       .p_max_kpa = preset.limits.p_max_kpa});
    }
  }
  return channels;
}

}  // namespace

EmulatedLab::EmulatedLab(EmulatedLabOptions options)
    : preset_(preset_named(options.preset)),
      options_(std::move(options)),
      channels_(options_.channels.empty() ? default_channels(preset_) : options_.channels),
      rng_(options_.seed) {
  try {
    check_channels(channels_, preset_.fmas);  // the rules the driver applies
  } catch (const DeviceError& e) {
    throw std::invalid_argument(std::string("emulated lab: ") + e.what());
  }
  if (!(options_.position_noise_mm >= 0.0) || !std::isfinite(options_.position_noise_mm))
    throw std::invalid_argument("emulated lab: position_noise_mm must be >= 0");
  const Eigen::Matrix3d& r = options_.calibration.rotation;
  if (!r.allFinite() || !(r.transpose() * r).isApprox(Eigen::Matrix3d::Identity(), 1e-9) || r.determinant() < 0.0)
    throw std::invalid_argument("emulated lab: the calibration rotation is not a rotation");
  if (!options_.calibration.translation_m.allFinite())
    throw std::invalid_argument("emulated lab: the calibration translation is not finite");
  tracker_from_base_ = r.transpose();

  // The chambers start vented: each register at the value that means 0 kPa.
  for (std::size_t c = 0; c < channels_.size(); ++c) raw_[c].store(raw_from_kpa(channels_[c], 0.0));

  // The physics runs without the SimPlant's own tracker model: the emulators are the tracker.
  control::PlantParams params = preset_.plant;
  params.tracker.ideal = true;
  plant_ = std::make_unique<SimPlant>(params, Seconds(std::chrono::duration<double>(kPeriod)));
  plant_->activate();
  publish(control::Command{});

  const auto by_address = [](const ModbusChannel& a, const ModbusChannel& b) { return a.address < b.address; };
  const auto [lo, hi] = std::minmax_element(channels_.begin(), channels_.end(), by_address);
  first_register_ = lo->address;
  ModbusEmulatorConfig modbus{.port = options_.modbus_port,
                              .first_register = first_register_,
                              .registers = hi->address - lo->address + 1,
                              .watchdog_register = kWatchdogRegister,
                              .watchdog_unit_ms = kWatchdogUnitMs,
                              .safe_values_register = kSafeValuesRegister};
  modbus_ = std::make_unique<ModbusEmulator>(
      modbus, [this](int first, std::span<const std::uint16_t> values) { on_write(first, values); });

  if (options_.tracker == TrackerKind::kNdi) {
    NdiEmulatorConfig ndi{.tools = preset_.fmas};
    ndi_ = std::make_unique<NdiEmulator>(ndi, [this](int tool, double) {
      return tool < preset_.fmas ? tracker_pose(tool) : ToolPose{.status = ToolStatus::kDisabled};
    });
  } else {
    igtl_names_ = options_.igtl_tools;
    if (igtl_names_.empty())
      for (int j = 0; j < preset_.fmas; ++j) igtl_names_.push_back("Tip" + std::to_string(j + 1) + "ToTracker");
    if (static_cast<int>(igtl_names_.size()) < preset_.fmas || static_cast<int>(igtl_names_.size()) > kMaxTools)
      throw std::invalid_argument("emulated lab: igtl_tools needs one name per FMA (at most " +
                                  std::to_string(kMaxTools) + ")");
    IgtlEmulatorConfig igtl{.tools = igtl_names_};
    const int fmas = preset_.fmas;
    igtl_ = std::make_unique<IgtlEmulator>(igtl, [this, fmas](int tool, double) -> std::optional<ToolPose> {
      if (tool >= fmas) return std::nullopt;
      return tracker_pose(tool);
    });
  }
}

EmulatedLab::~EmulatedLab() { stop(); }

void EmulatedLab::start() {
  if (started_) throw std::logic_error("emulated lab: start() called twice");
  started_ = true;
  stop_.store(false);
  thread_ = std::thread([this] { run(); });
  pthread_setname_np(thread_.native_handle(), "lab-physics");  // for perf / top -H
  running_ = true;
  try {
    modbus_->start();
    if (igtl_) igtl_->start();
  } catch (...) {
    stop();
    throw;
  }
}

void EmulatedLab::stop() noexcept {
  if (!running_) return;
  running_ = false;
  if (igtl_) igtl_->stop();
  ndi_.reset();  // closes the pseudo-terminal: a driver still attached reads EIO
  modbus_->stop();
  stop_.store(true);
  if (thread_.joinable()) thread_.join();
}

LabConfig EmulatedLab::lab_config() const {
  if (!running_) throw std::logic_error("emulated lab: lab_config() needs a started lab");
  LabConfig config;
  config.tracker = options_.tracker;
  if (ndi_) {
    config.ndi.device = ndi_->device_path();
    config.ndi.soft_reset = true;
    config.ndi.tools = preset_.fmas;
    // A pty answers in microseconds; the margin is for a machine busy with other work.
    config.ndi.reply_timeout = std::chrono::milliseconds(500);
    config.ndi.slow_reply_timeout = std::chrono::milliseconds(3000);
    // No UART to drain before a switch, but the emulator must have read the command (COMM's
    // OKAY proves it; a RESET has no answer at the old rate): a margin for a loaded machine.
    config.ndi.baud_switch_delay = std::chrono::milliseconds(30);
  }
  if (igtl_) {
    config.igtl.host = "127.0.0.1";
    config.igtl.port = igtl_->port();
    config.igtl.tools = igtl_names_;
    config.igtl.connect_timeout = std::chrono::milliseconds(2000);
    config.igtl.idle_timeout = std::chrono::milliseconds(1000);
  }
  config.modbus.host = "127.0.0.1";
  config.modbus.port = modbus_->port();
  config.modbus.channels = channels_;
  // A real module answers in a few ms; the margins are for a loaded machine, within SPEC §8's
  // 0.5 s: a late reply costs one response timeout and a reconnect, only a loss longer than
  // fault_after is an actuator fault.
  config.modbus.response_timeout = std::chrono::milliseconds(100);
  config.modbus.fault_after = std::chrono::milliseconds(400);
  config.modbus.module_watchdog = ModbusModuleWatchdog{.timeout_register = kWatchdogRegister,
                                                       .timeout = kModuleWatchdogTimeout,
                                                       .timeout_unit_ms = kWatchdogUnitMs,
                                                       .safe_values_register = kSafeValuesRegister};
  config.calibration = options_.calibration;
  SafetyLimits safety;
  for (auto& fma : safety.p_max_kpa) fma.fill(preset_.limits.p_max_kpa);
  config.safety = safety;
  return config;
}

control::Vec3 EmulatedLab::true_tip() const { return true_pose(preset_.fmas - 1).position_m; }

control::Pose EmulatedLab::true_pose(int fma) const {
  if (fma < 0 || fma >= preset_.fmas) throw std::out_of_range("emulated lab: no such FMA");
  std::lock_guard lock(mutex_);
  return state_.pose[static_cast<std::size_t>(fma)];
}

std::array<double, control::kChambers> EmulatedLab::applied_kpa(int fma) const {
  if (fma < 0 || fma >= preset_.fmas) throw std::out_of_range("emulated lab: no such FMA");
  std::lock_guard lock(mutex_);
  return state_.applied_kpa[static_cast<std::size_t>(fma)];
}

std::array<double, control::kChambers> EmulatedLab::chamber_kpa(int fma) const {
  if (fma < 0 || fma >= preset_.fmas) throw std::out_of_range("emulated lab: no such FMA");
  std::lock_guard lock(mutex_);
  return state_.chamber_kpa[static_cast<std::size_t>(fma)];
}

void EmulatedLab::set_tip_force(const control::Vec3& force_n) {
  if (!force_n.allFinite()) throw std::invalid_argument("emulated lab: tip force must be finite");
  std::lock_guard lock(mutex_);
  force_n_ = force_n;
  force_changed_.store(true, std::memory_order_release);
}

double EmulatedLab::sim_time_s() const {
  std::lock_guard lock(mutex_);
  return state_.t_s;
}

void EmulatedLab::on_write(int first_address, std::span<const std::uint16_t> values) noexcept {
  for (std::size_t c = 0; c < channels_.size(); ++c) {
    const long i = channels_[c].address - first_address;
    if (i >= 0 && i < static_cast<long>(values.size())) raw_[c].store(values[static_cast<std::size_t>(i)]);
  }
}

ToolPose EmulatedLab::tracker_pose(int tool) {
  const Calibration& cal = options_.calibration;
  std::lock_guard lock(mutex_);
  const control::Pose& tip = state_.pose[static_cast<std::size_t>(tool)];
  ToolPose out;
  out.status = ToolStatus::kOk;
  out.position_mm = 1000.0 * (tracker_from_base_ * (tip.position_m - cal.translation_m));
  for (int k = 0; k < 3; ++k) out.position_mm[k] += options_.position_noise_mm * normal_(rng_);
  out.rotation =
      Eigen::Quaterniond(tracker_from_base_ * tip.rotation) * cal.tool_to_tip[static_cast<std::size_t>(tool)].inverse();
  out.rotation.normalize();
  return out;
}

void EmulatedLab::publish(const control::Command& applied) noexcept {
  std::lock_guard lock(mutex_);
  state_.t_s = plant_->time_s();
  for (int j = 0; j < preset_.fmas; ++j) {
    const auto f = static_cast<std::size_t>(j);
    state_.pose[f] = plant_->true_pose(j);
    state_.applied_kpa[f] = applied.fma[f].pressure_kpa;
    state_.chamber_kpa[f] = plant_->pressure_kpa(j);
  }
}

void EmulatedLab::run() noexcept {
  const auto period = std::chrono::duration_cast<SteadyClock::duration>(kPeriod);
  const double p_max_kpa = preset_.plant.regulator.p_max_kpa;
  control::Command command;
  command.fmas = preset_.fmas;
  auto deadline = SteadyClock::now();
  while (!stop_.load(std::memory_order_relaxed)) {
    deadline += period;
    std::this_thread::sleep_until(deadline);
    // Periods missed while this thread was not running are stepped now: sim time keeps to the
    // wall clock the drivers' timestamps use. Beyond kMaxCatchUp the sim falls behind instead
    // of taking one huge step.
    const auto now = SteadyClock::now();
    auto periods = 1 + (now - deadline) / period;
    if (periods > 1) {
      late_steps_.fetch_add(1, std::memory_order_relaxed);
      if (periods > kMaxCatchUp) {
        periods = kMaxCatchUp;
        deadline = now;
      } else {
        deadline += (periods - 1) * period;
      }
    }
    // The regulator model clamps to its range too; clamping here makes applied_kpa() say so.
    for (std::size_t c = 0; c < channels_.size(); ++c) {
      const ModbusChannel& ch = channels_[c];
      command.fma[static_cast<std::size_t>(ch.fma)].pressure_kpa[static_cast<std::size_t>(ch.chamber)] =
          std::clamp(kpa_from_raw(ch, raw_[c].load()), 0.0, p_max_kpa);
    }
    if (force_changed_.exchange(false, std::memory_order_acq_rel)) {
      std::lock_guard lock(mutex_);
      plant_->set_tip_force(force_n_);
    }
    // A diverged plant latches its fault and steps its reset state: the tracker shows it at rest.
    (void)plant_->write(Seconds(0.0), Seconds(kPeriod * periods), command);
    publish(command);
    steps_.fetch_add(1, std::memory_order_relaxed);
  }
}

}  // namespace softarm::hardware
