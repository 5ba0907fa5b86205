// Hardware in the loop without the hardware (SPEC §8): the regulator at 1 kHz on absolute
// deadlines drives the real drivers (NdiTracker / IgtlTracker, ModbusOutput) behind
// HardwarePlant and SafePlant, and they talk to emulators backed by the simulated plant running
// in real time. What is asserted is what the lab would see: the true tip reaches the target, the
// chambers get the pressures the controller asked for, a stalled tracker ends in hold, vent and
// fault as SPEC §8 says, and so does a silent output module (a dropped link made again does not).
//
// Real time: each test runs seconds of wall clock; ctest must not run them in parallel with other
// real-time tests (the test file's own tests run one after another).
#include "hardware/emulated_lab.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <memory>
#include <optional>
#include <string>
#include <thread>

#include "control/kinematics.hpp"
#include "control/presets.hpp"
#include "control/regulator.hpp"
#include "control/workspace.hpp"
#include "hardware/hardware_plant.hpp"
#include "hardware/safety.hpp"
#include "tests/closed_loop/model_tip.hpp"
#include "tests/hardware/driver_support.hpp"

namespace softarm::hardware {
namespace {

using control::Vec3;
using std::chrono::duration;
using std::chrono::milliseconds;

constexpr double kBand_m = 1e-3;
constexpr double kSettledFor_s = 1.5;  // in the band this long counts as reached for good

using testing::model_tip;
using testing::wait_until;

// Error over the regulated coordinates, as the closed-loop tests measure it.
double regulated_error(const control::Preset& preset, const Vec3& tip, const Vec3& target) {
  double sum = 0.0;
  for (int c = 0; c < preset.channel_count; ++c) {
    const int k = preset.channels[c].coordinate;
    sum += (tip[k] - target[k]) * (tip[k] - target[k]);
  }
  return std::sqrt(sum);
}

// The same regulator on the SimPlant alone (its tracker model: 40 Hz, 15 ms latency, noise), in
// sim time: what the drivers' path is compared with.
double simulated_settle_s(const control::Preset& preset, const Vec3& target, double duration_s) {
  SimPlant plant(preset.plant, Seconds(preset.control_period_s));
  control::Regulator regulator(preset);
  control::Measurement m;
  control::Command cmd;
  plant.activate();
  const Seconds period(preset.control_period_s);
  plant.read(Seconds(0.0), period, m);
  regulator.reset(m);
  const control::Reach reach = control::reach(preset, target);
  regulator.set_target(target, &reach.joints);
  double last_outside_s = 0.0;
  double error = 0.0;
  for (double t = 0.0; t < duration_s; t += preset.control_period_s) {
    plant.read(Seconds(t), period, m);
    m.period_s = preset.control_period_s;
    regulator.update(m, cmd);
    plant.write(Seconds(t), period, cmd);
    error = regulated_error(preset, plant.true_tip(), target);
    if (error > kBand_m) last_outside_s = t;
  }
  return error <= kBand_m ? last_outside_s : std::nan("");
}

// The control loop of the server, reduced to what these tests need: the emulated lab, the
// hardware plant its lab_config() describes under the safety layer, the regulator, one tick per
// millisecond on absolute deadlines with the measured period.
class LabLoop {
 public:
  explicit LabLoop(EmulatedLabOptions options) : lab_(std::move(options)), preset_(lab_.preset()), regulator_(preset_) {
    lab_.start();
    const LabConfig config = lab_.lab_config();
    auto hardware = make_hardware_plant(config, preset_.fmas);
    hardware_ = hardware.get();
    plant_ = std::make_unique<SafePlant>(std::move(hardware), config.safety.value());
    plant_->activate();
    command_.fmas = preset_.fmas;
    epoch_ = SteadyClock::now();
    deadline_ = last_ = epoch_;
  }
  ~LabLoop() {
    plant_->deactivate();
    lab_.stop();
  }

  void set_target(const Vec3& target_m) {
    target_m_ = target_m;
    joints_ = control::reach(preset_, target_m).joints;
    if (regulating_) regulator_.set_target(target_m_, &joints_);
  }

  // One control tick. The regulator starts from the first complete tracker frame; before it and
  // after a fault the command is all zeros.
  void tick() {
    deadline_ += std::chrono::duration_cast<SteadyClock::duration>(milliseconds(1));
    std::this_thread::sleep_until(deadline_);
    const SteadyClock::time_point now = SteadyClock::now();
    const Seconds period = now - last_;
    last_ = now;
    max_period_s_ = std::max(max_period_s_, period.count());
    if (period > milliseconds(2)) ++overruns_;
    if (now - deadline_ > milliseconds(20)) deadline_ = now;  // a long preemption: no burst after it
    ++ticks_;
    const Seconds t = now - epoch_;
    status_ = plant_->read(t, period, m_);
    m_.period_s = period.count();
    if (m_.hold) ++hold_ticks_;
    if (m_.fresh) {
      if (fresh_ > 0) max_fresh_gap_s_ = std::max(max_fresh_gap_s_, duration<double>(now - last_fresh_).count());
      last_fresh_ = now;
    }
    if (status_ == PlantStatus::kOk) {
      max_frame_age_s_ = std::max(max_frame_age_s_, m_.frame_age_s);
      if (m_.fresh) {
        fresh_age_sum_s_ += m_.frame_age_s;
        ++fresh_;
      }
    }
    if (!regulating_ && status_ == PlantStatus::kOk && m_.fresh) {
      regulator_.reset(m_);
      regulator_.set_target(target_m_, &joints_);
      regulating_ = true;
      regulating_since_ = now;
    }
    if (frozen_) {
      // command_ stays: the pressures asked for stop changing.
    } else if (regulating_ && status_ != PlantStatus::kFault) {
      regulator_.update(m_, command_);
    } else {
      command_ = control::Command{};
      command_.fmas = preset_.fmas;
    }
    plant_->write(t, period, command_);
  }

  void run_for(double seconds) {
    const auto span = std::chrono::duration_cast<SteadyClock::duration>(duration<double>(seconds));
    const auto until = SteadyClock::now() + span;
    while (SteadyClock::now() < until) tick();
  }

  struct Reach {
    std::optional<double> settle_s;  // since the regulator started; unset: not settled in time
    double final_error_m = 0.0;
    std::string state;  // the safety state at the end, in words
  };
  // Runs until the true tip has been within kBand_m of the target (regulated coordinates) for
  // kSettledFor_s, or `timeout_s` after the regulator started.
  Reach run_to_target(double timeout_s) {
    double last_outside_s = 0.0;
    double error = 0.0;
    while (true) {
      tick();
      if (!regulating_) {
        if (ticks_ > 3000) break;  // no tracker frame in 3 s
        continue;
      }
      const double t_s = duration<double>(SteadyClock::now() - regulating_since_).count();
      error = regulated_error(preset_, lab_.true_tip(), target_m_);
      if (error > kBand_m) last_outside_s = t_s;
      if (t_s - last_outside_s >= kSettledFor_s || t_s > timeout_s) break;
      if (plant_->state() == SafetyState::kFault) break;
    }
    Reach out;
    out.final_error_m = error;
    out.state = describe_state();
    if (error <= kBand_m && regulating_ && plant_->state() != SafetyState::kFault) out.settle_s = last_outside_s;
    return out;
  }

  void freeze_command() { frozen_ = true; }

  // The safety state in words, with the drivers' last errors: what a failed expectation needs.
  std::string describe_state() {
    const DeviceCounters& out = hardware_->output().counters();
    const DeviceCounters& in = hardware_->tracker().counters();
    return std::string(to_string(plant_->state())) + " (" + to_string(plant_->fault()) + "); tracker " +
           to_string(hardware_->tracker().health()) + " '" + hardware_->tracker().last_error() + "' (" +
           std::to_string(in.frames.load()) + " frames, " + std::to_string(in.timeouts.load()) + " timeouts, " +
           std::to_string(in.retries.load()) + " retries, " + std::to_string(in.crc_errors.load()) + " CRC errors, " +
           std::to_string(in.skipped.load()) + " skipped), outputs " + to_string(hardware_->output().health()) + " '" +
           hardware_->output().last_error() + "' (" + std::to_string(out.timeouts.load()) + " timeouts, " +
           std::to_string(out.reconnects.load()) + " reconnects); longest control period " +
           std::to_string(max_period_s_ * 1e3) + " ms, longest wait for a tracker frame " +
           std::to_string(max_fresh_gap_s_ * 1e3) + " ms";
  }

  void report(const char* what) const {
    std::printf(
        "[ %s ] %ld ticks, %ld over 2 ms, longest period %.1f ms, hold ticks %ld; %ld frames, age when "
        "fresh %.2f ms (mean), longest gap %.1f ms, oldest %.1f ms; lab: %llu steps, %llu late\n",
        what, ticks_, overruns_, max_period_s_ * 1e3, hold_ticks_, fresh_,
        fresh_ > 0 ? fresh_age_sum_s_ / static_cast<double>(fresh_) * 1e3 : 0.0, max_fresh_gap_s_ * 1e3,
        max_frame_age_s_ * 1e3, static_cast<unsigned long long>(lab_.steps()),
        static_cast<unsigned long long>(lab_.late_steps()));
  }

  EmulatedLab& lab() { return lab_; }
  SafePlant& plant() { return *plant_; }
  HardwarePlant& hardware() { return *hardware_; }
  const control::Preset& preset() const { return preset_; }
  const control::Measurement& measurement() const { return m_; }
  const control::Command& command() const { return command_; }
  PlantStatus status() const { return status_; }
  bool regulating() const { return regulating_; }

 private:
  EmulatedLab lab_;
  control::Preset preset_;
  control::Regulator regulator_;
  std::unique_ptr<SafePlant> plant_;
  HardwarePlant* hardware_ = nullptr;
  Vec3 target_m_ = Vec3::Zero();
  control::JointVars joints_{};
  control::Measurement m_;
  control::Command command_;
  PlantStatus status_ = PlantStatus::kStale;
  bool regulating_ = false;
  bool frozen_ = false;
  SteadyClock::time_point epoch_, deadline_, last_, regulating_since_;
  long ticks_ = 0;
  long overruns_ = 0;
  long hold_ticks_ = 0;
  double max_period_s_ = 0.0;
  SteadyClock::time_point last_fresh_{};
  double max_fresh_gap_s_ = 0.0;  // longest wait for a complete tracker frame
  long fresh_ = 0;                // ticks with a new tracker frame
  double fresh_age_sum_s_ = 0.0;  // their frame ages: the driver's delivery delay
  double max_frame_age_s_ = 0.0;
};

// One raw step of the default scaling (0..4095 = 0..p_max): rounding is within half of it.
double half_step_kpa(const ModbusChannel& c) {
  return 0.5 * (c.p_max_kpa - c.p_min_kpa) / std::abs(c.raw_max - c.raw_min) + 1e-9;
}

// After the loop has reached its target: hold the command still, then the chambers of the
// simulated plant must get exactly what the safety layer passed on, through the registers.
void expect_pressures_arrive(LabLoop& loop) {
  loop.freeze_command();
  loop.run_for(0.2);  // several Modbus write periods, and the slew limit has caught up
  const control::Command& applied = loop.plant().applied();
  double largest_kpa = 0.0;
  for (const ModbusChannel& c : loop.lab().channels()) {
    const double wanted = applied.fma[c.fma].pressure_kpa[c.chamber];
    EXPECT_NEAR(wanted, loop.command().fma[c.fma].pressure_kpa[c.chamber], 1e-9)
        << "the safety layer changed a settled command";
    EXPECT_NEAR(loop.lab().applied_kpa(c.fma)[c.chamber], wanted, half_step_kpa(c))
        << "fma " << c.fma << " chamber " << c.chamber;
    largest_kpa = std::max(largest_kpa, wanted);
  }
  EXPECT_GT(largest_kpa, 1.0) << "a bent FMA needs pressure";
  EXPECT_GT(loop.lab().modbus().write_requests(), 100u);
  EXPECT_EQ(loop.lab().modbus().last_write_count(), static_cast<int>(loop.lab().channels().size()));
}

// The base-frame tip the drivers deliver is the plant's own (the calibration inverted right):
// with the arm at rest (after expect_pressures_arrive held the command), within the protocols'
// resolution (NDI: 0.01 mm, 1e-4 per quaternion component) and 5 sigma of the position noise.
void expect_measured_tip_is_true_tip(const LabLoop& loop, EmulatedLab& lab, double noise_mm = 0.0) {
  const int fmas = loop.preset().fmas;
  for (int j = 0; j < fmas; ++j) {
    const control::Pose truth = lab.true_pose(j);
    const control::Pose& measured = loop.measurement().tip[j];
    EXPECT_LT((measured.position_m - truth.position_m).norm(), 5e-5 + 5e-3 * noise_mm * std::sqrt(3.0)) << "fma " << j;
    EXPECT_LT((measured.rotation - truth.rotation).norm(), 2e-3) << "fma " << j;
  }
}

void expect_reached(const LabLoop::Reach& r, double within_s, const char* what) {
  ASSERT_TRUE(r.settle_s.has_value()) << what << ": final error " << r.final_error_m * 1e3 << " mm, " << r.state;
  EXPECT_LE(*r.settle_s, within_s) << what;
  std::printf("[ %s ] within 1 mm for good after %.2f s, final error %.3f mm\n", what, *r.settle_s,
              r.final_error_m * 1e3);
}

// The closed loop through the drivers: the true tip reaches `target` (within 1 mm for good)
// within `within_s` with the safety layer ok all along, over the lab's tracker; then the chambers
// get the pressures asked for, and the tip the drivers measure is the plant's own (within 5
// sigma of the emulator's position noise).
void expect_reaches_through_drivers(LabLoop& loop, const Vec3& target, double within_s, const char* what,
                                    double noise_mm = 0.0) {
  loop.set_target(target);
  const LabLoop::Reach r = loop.run_to_target(within_s + 0.5);
  loop.report(what);
  expect_reached(r, within_s, what);
  EXPECT_EQ(loop.plant().state(), SafetyState::kOk) << loop.describe_state();
  EXPECT_EQ(loop.hardware().tracker().name(), loop.lab().ndi() != nullptr ? "ndi" : "igtl");
  expect_pressures_arrive(loop);
  expect_measured_tip_is_true_tip(loop, loop.lab(), noise_mm);
}

TEST(EmulatedLabLoop, Fma1ThroughNdiReachesTargetWithin1mmIn10s) {
  const control::Preset preset = *control::find_preset("fma-1");
  const Vec3 target = model_tip(preset, 0.9, 0.6);
  std::printf("[ reference ] simulated plant alone: %.2f s\n", simulated_settle_s(preset, target, 12.0));

  LabLoop loop(EmulatedLabOptions{.preset = "fma-1", .tracker = TrackerKind::kNdi});
  expect_reaches_through_drivers(loop, target, 10.0, "fma-1 ndi");
}

TEST(EmulatedLabLoop, Fma1ThroughOpenIgtLinkReachesTargetWithin1mmIn10s) {
  constexpr double kNoise_mm = 0.1;
  const control::Preset preset = *control::find_preset("fma-1");
  const Vec3 target = model_tip(preset, 0.5, -0.7);
  std::printf("[ reference ] simulated plant alone: %.2f s\n", simulated_settle_s(preset, target, 12.0));

  // A tracker that sees the arm from elsewhere: rotated, shifted, the sensor turned in its tip.
  Calibration calibration;
  calibration.rotation = Eigen::AngleAxisd(0.7, Eigen::Vector3d(1.0, -2.0, 0.5).normalized()).toRotationMatrix();
  calibration.translation_m = Eigen::Vector3d(0.12, -0.05, 0.3);
  calibration.tool_to_tip[0] = Eigen::Quaterniond(Eigen::AngleAxisd(1.1, Eigen::Vector3d::UnitZ()));
  // and Aurora-like jitter (0.1 mm per axis, as the simulated tracker of the preset).
  LabLoop loop(EmulatedLabOptions{
      .preset = "fma-1", .tracker = TrackerKind::kIgtl, .calibration = calibration, .position_noise_mm = kNoise_mm});
  expect_reaches_through_drivers(loop, target, 10.0, "fma-1 igtl", kNoise_mm);
}

TEST(EmulatedLabLoop, Fma2WithTwoNdiToolsReachesTargetWithin1mmIn20s) {
  const control::Preset preset = *control::find_preset("fma-2");
  const Vec3 target = model_tip(preset, 0.6, 0.6, 0.3);
  std::printf("[ reference ] simulated plant alone: %.2f s\n", simulated_settle_s(preset, target, 21.0));

  Calibration calibration;
  calibration.rotation = Eigen::AngleAxisd(-2.0, Eigen::Vector3d::UnitX()).toRotationMatrix();
  calibration.translation_m = Eigen::Vector3d(0.0, 0.05, -0.2);
  calibration.tool_to_tip[1] = Eigen::Quaterniond(Eigen::AngleAxisd(0.4, Eigen::Vector3d::UnitY()));
  LabLoop loop(EmulatedLabOptions{.preset = "fma-2", .tracker = TrackerKind::kNdi, .calibration = calibration});
  expect_reaches_through_drivers(loop, target, 20.0, "fma-2 ndi");
}

// Ticks until `done` or `timeout`; returns the time since `from` at which `done` first held.
template <typename Done>
std::optional<double> run_until(LabLoop& loop, SteadyClock::time_point from, double timeout_s, Done done) {
  while (duration<double>(SteadyClock::now() - from).count() < timeout_s) {
    loop.tick();
    if (done()) return duration<double>(SteadyClock::now() - from).count();
  }
  return std::nullopt;
}

bool all_vented(EmulatedLab& lab) {
  for (int j = 0; j < lab.preset().fmas; ++j)
    for (double p : lab.applied_kpa(j))
      if (p != 0.0) return false;
  for (std::uint16_t raw : lab.modbus().outputs())
    if (raw != 0) return false;
  return true;
}

double total_applied_kpa(EmulatedLab& lab) {
  double sum = 0.0;
  for (int j = 0; j < lab.preset().fmas; ++j)
    for (double p : lab.applied_kpa(j)) sum += p;
  return sum;
}

// SPEC §8: no fresh frame for 100 ms holds the pressures (estimators frozen), 500 ms vents and
// faults, through the whole chain: emulator stall, driver, hardware plant, safety layer, outputs.
void stalled_tracker_holds_then_vents(TrackerKind kind) {
  const control::Preset preset = *control::find_preset("fma-1");
  LabLoop loop(EmulatedLabOptions{.preset = "fma-1", .tracker = kind});
  loop.set_target(model_tip(preset, 0.8, 0.3));
  loop.run_for(1.5);
  ASSERT_TRUE(loop.regulating());
  ASSERT_EQ(loop.plant().state(), SafetyState::kOk);
  ASSERT_GT(total_applied_kpa(loop.lab()), 10.0) << "the arm should be moving";

  const SteadyClock::time_point stalled = SteadyClock::now();
  if (kind == TrackerKind::kNdi)
    loop.lab().ndi()->stall(milliseconds(2000));
  else
    loop.lab().igtl()->stall_for(milliseconds(2000));

  // The state changes at the first tick whose frame age is past the limit: the frame age that tick
  // saw exceeds the limit by at most that tick's period (and a little of the tick's own work). The
  // wall clock since the stall bounds it only loosely: it counts the machine's load too.
  const SafetyLimits& limits = loop.plant().limits();
  const auto expect_changed_at = [&](double limit_s, const char* what) {
    const control::Measurement& m = loop.measurement();
    EXPECT_GT(m.frame_age_s, limit_s) << what;
    EXPECT_LE(m.frame_age_s, limit_s + m.period_s + 0.005)
        << what << " came late (tick period " << m.period_s * 1e3 << " ms)";
  };
  const std::optional<double> hold_s =
      run_until(loop, stalled, 1.0, [&] { return loop.plant().state() == SafetyState::kHold; });
  ASSERT_TRUE(hold_s.has_value()) << "no hold";
  EXPECT_TRUE(loop.measurement().hold);
  expect_changed_at(limits.hold_after_s, "hold");
  const double hold_age_s = loop.measurement().frame_age_s;
  EXPECT_GE(*hold_s, 0.05);
  EXPECT_LE(*hold_s, 0.45);
  // Held: the chambers keep the pressures of the moment the tracker went quiet.
  const control::Command held = loop.plant().applied();
  const std::optional<double> fault_s =
      run_until(loop, stalled, 1.5, [&] { return loop.plant().state() == SafetyState::kFault; });
  ASSERT_TRUE(fault_s.has_value()) << "no fault";
  EXPECT_EQ(loop.plant().fault(), FaultCode::kTrackerLost);
  expect_changed_at(limits.fault_after_s, "fault");
  EXPECT_GE(*fault_s, 0.45);
  EXPECT_LE(*fault_s, 1.3);
  std::printf("[ stall ] hold after %.0f ms (frame age %.1f ms), fault after %.0f ms (frame age %.1f ms)\n",
              *hold_s * 1e3, hold_age_s * 1e3, *fault_s * 1e3, loop.measurement().frame_age_s * 1e3);
  double held_kpa = 0.0;
  for (int k = 0; k < control::kChambers; ++k) held_kpa += held.fma[0].pressure_kpa[k];
  EXPECT_GT(held_kpa, 10.0) << "hold is not vent";

  const std::optional<double> vented_s = run_until(loop, stalled, 2.0, [&] { return all_vented(loop.lab()); });
  ASSERT_TRUE(vented_s.has_value()) << "chambers not vented";
  EXPECT_LE(*vented_s - *fault_s, 0.3) << "venting took longer than a few Modbus writes (on a busy machine)";
  EXPECT_EQ(loop.status(), PlantStatus::kFault);
  if (kind == TrackerKind::kNdi) loop.lab().ndi()->clear_faults();  // TSTOP: at teardown is answered
}

TEST(EmulatedLabFaults, StalledNdiHoldsThenVentsAndFaults) { stalled_tracker_holds_then_vents(TrackerKind::kNdi); }

TEST(EmulatedLabFaults, StalledOpenIgtLinkHoldsThenVentsAndFaults) {
  stalled_tracker_holds_then_vents(TrackerKind::kIgtl);
}

// fma-1 on its way to a target that takes pressure, the safety layer content.
void pressurise(LabLoop& loop) {
  loop.set_target(model_tip(*control::find_preset("fma-1"), 0.8, -0.3));
  loop.run_for(1.0);
  ASSERT_EQ(loop.plant().state(), SafetyState::kOk);
  ASSERT_GT(total_applied_kpa(loop.lab()), 10.0);
}

// Issue 9, item 13: a dropped link that the driver makes again at once is no fault (it used to
// be one: any Modbus error latched an actuator fault).
TEST(EmulatedLabFaults, DroppedModbusLinkIsMadeAgainWithoutAFault) {
  LabLoop loop(EmulatedLabOptions{.preset = "fma-1"});
  ASSERT_NO_FATAL_FAILURE(pressurise(loop));
  for (int i = 0; i < 5; ++i) {
    const std::uint64_t connections = loop.lab().modbus().connections();
    loop.lab().modbus().drop_connection();
    ASSERT_TRUE(
        run_until(loop, SteadyClock::now(), 2.0, [&] { return loop.lab().modbus().connections() > connections; }));
    loop.run_for(0.2);
  }
  EXPECT_NE(loop.plant().state(), SafetyState::kFault) << to_string(loop.plant().fault());
  EXPECT_GT(total_applied_kpa(loop.lab()), 10.0) << "still pressurised, still regulating";
}

// A module that stops answering is a sustained loss: an actuator fault after fault_after, within
// SPEC §8's 0.5 s; and the module's own watchdog (item 12) has vented the chambers before that,
// since no write reached it.
TEST(EmulatedLabFaults, SilentModbusModuleVentsItselfAndIsAnActuatorFault) {
  LabLoop loop(EmulatedLabOptions{.preset = "fma-1"});
  ASSERT_NO_FATAL_FAILURE(pressurise(loop));

  const SteadyClock::time_point silenced = SteadyClock::now();
  loop.lab().modbus().stall_for(milliseconds(1500));
  const std::optional<double> vented_s = run_until(loop, silenced, 1.0, [&] { return all_vented(loop.lab()); });
  const std::optional<double> fault_s =
      run_until(loop, silenced, 1.5, [&] { return loop.plant().state() == SafetyState::kFault; });
  std::printf("[ modbus silent ] module vented itself after %.0f ms, actuator fault after %.0f ms\n",
              vented_s.value_or(NAN) * 1e3, fault_s.value_or(NAN) * 1e3);
  ASSERT_TRUE(vented_s.has_value()) << "the module's watchdog did not vent";
  EXPECT_GE(*vented_s, 0.15);
  EXPECT_LE(*vented_s, 0.5);
  EXPECT_EQ(loop.lab().modbus().watchdog_trips(), 1u);
  ASSERT_TRUE(fault_s.has_value()) << "no fault";
  EXPECT_EQ(loop.plant().fault(), FaultCode::kActuator);
  EXPECT_GE(*fault_s, 0.3);
  EXPECT_LE(*fault_s, 0.5 + 0.3) << "fault_after (0.4 s) and a tick, on a busy machine";
  // When it answers again the driver writes the vent the safety layer keeps asking for.
  ASSERT_TRUE(run_until(loop, silenced, 4.0, [&] {
    return SteadyClock::now() - silenced > milliseconds(1500) && loop.hardware().output().health() == DeviceHealth::kOk;
  }));
  loop.run_for(0.3);
  EXPECT_TRUE(all_vented(loop.lab()));
  EXPECT_EQ(loop.plant().state(), SafetyState::kFault) << "latched until reset";
}

// Waits until the lab's tip has moved less than 10 um in z over 0.1 s of sim time (sim time, not
// the wall clock: a preempted physics thread does not pass for an arm at rest).
bool tip_at_rest(EmulatedLab& lab, milliseconds timeout = milliseconds(5000)) {
  double last_sim_s = lab.sim_time_s();
  double last_z = lab.true_tip().z();
  return wait_until(
      [&] {
        const double sim_s = lab.sim_time_s();
        if (sim_s - last_sim_s < 0.1) return false;
        const double z = lab.true_tip().z();
        const bool still = std::abs(z - last_z) < 1e-5;
        last_sim_s = sim_s;
        last_z = z;
        return still;
      },
      timeout);
}

TEST(EmulatedLab, DefaultChannelsAndConfigurationPointAtTheEmulators) {
  EmulatedLab lab(EmulatedLabOptions{.preset = "fma-2", .tracker = TrackerKind::kIgtl});
  EXPECT_THROW(lab.lab_config(), std::logic_error);
  const SteadyClock::time_point started = SteadyClock::now();  // sim time counts from start()
  lab.start();
  const LabConfig config = lab.lab_config();
  EXPECT_EQ(config.tracker, TrackerKind::kIgtl);
  EXPECT_EQ(config.igtl.host, "127.0.0.1");
  EXPECT_EQ(config.igtl.port, lab.igtl()->port());
  EXPECT_EQ(config.igtl.tools, (std::vector<std::string>{"Tip1ToTracker", "Tip2ToTracker"}));
  EXPECT_EQ(config.modbus.port, lab.modbus().port());
  ASSERT_EQ(config.modbus.channels.size(), 6u);
  for (int i = 0; i < 6; ++i) {
    EXPECT_EQ(config.modbus.channels[i].address, i);
    EXPECT_EQ(config.modbus.channels[i].fma, i / 3);
    EXPECT_EQ(config.modbus.channels[i].raw_max, 4095);
    EXPECT_EQ(config.modbus.channels[i].p_max_kpa, lab.preset().limits.p_max_kpa);
  }
  ASSERT_TRUE(config.safety.has_value());
  EXPECT_EQ(config.safety->p_max_kpa[1][2], lab.preset().limits.p_max_kpa);
  // Vented, the arm along +y sags under its weight; the physics keeps to the wall clock (300 ms
  // of it measured here, not a wait for a condition).
  std::this_thread::sleep_for(milliseconds(300));
  const double sim_s = lab.sim_time_s();
  const double wall_s = duration<double>(SteadyClock::now() - started).count();
  // Stepping: one wake-up steps every period it missed, so on a busy machine there are fewer
  // steps than periods; the sim time below is the measure.
  EXPECT_GT(lab.steps(), 30u);
  // Late steps catch up (a stall of the whole machine beyond kMaxCatchUp leaves it behind); sim
  // time never runs ahead of the wall clock since start() (one step of slack).
  EXPECT_LE(sim_s, wall_s + 0.001);
  EXPECT_GE(sim_s, 0.5 * wall_s);
  // The sag still swings by a millimetre or two at first: wait for the arm to come to rest.
  ASSERT_TRUE(tip_at_rest(lab)) << "tip z " << lab.true_tip().z() * 1e3 << " mm";
  EXPECT_GT(lab.true_tip().y(), 0.9 * 2 * lab.preset().model.length_m);
  const double sag_z = lab.true_tip().z();
  EXPECT_LT(sag_z, -1e-4);
  // A downward push on the tip of about the arm's own weight (3.4 g) adds to the sag (~11 mm).
  lab.set_tip_force(Vec3(0.0, 0.0, -0.03));
  EXPECT_TRUE(wait_until([&] { return lab.true_tip().z() < sag_z - 5e-3; }))
      << "sag " << sag_z * 1e3 << " mm, pushed " << lab.true_tip().z() * 1e3 << " mm";
  EXPECT_EQ(lab.applied_kpa(1), (std::array<double, 3>{0.0, 0.0, 0.0}));
  lab.stop();
  lab.stop();
  EXPECT_THROW(lab.start(), std::logic_error);
}

TEST(EmulatedLab, ModbusPortAndInvalidOptions) {
  EXPECT_THROW(EmulatedLab(EmulatedLabOptions{.preset = "no-such"}), std::invalid_argument);
  EXPECT_THROW(EmulatedLab(EmulatedLabOptions{.preset = "paper-sim"}), std::invalid_argument);
  EXPECT_THROW(EmulatedLab(EmulatedLabOptions{.channels = {ModbusChannel{.fma = 1}}}), std::invalid_argument);
  const std::vector<ModbusChannel> same_address = {ModbusChannel{.address = 0},
                                                   ModbusChannel{.chamber = 1, .address = 0}};
  EXPECT_THROW(EmulatedLab(EmulatedLabOptions{.channels = same_address}), std::invalid_argument);
  Calibration skew;
  skew.rotation(0, 1) = 0.5;
  EXPECT_THROW(EmulatedLab(EmulatedLabOptions{.calibration = skew}), std::invalid_argument);
  EXPECT_THROW(EmulatedLab(EmulatedLabOptions{.preset = "fma-2", .tracker = TrackerKind::kIgtl, .igtl_tools = {"Tip"}}),
               std::invalid_argument);
  EXPECT_THROW(EmulatedLab(EmulatedLabOptions{.position_noise_mm = -1.0}), std::invalid_argument);

  // A fixed port: take a free one, then have the lab listen there; a second lab cannot.
  int port = 0;
  {
    ModbusEmulator probe;
    probe.start();
    port = probe.port();
  }
  EmulatedLab lab(EmulatedLabOptions{.modbus_port = port});
  lab.start();
  EXPECT_EQ(lab.modbus().port(), port);
  EXPECT_EQ(lab.lab_config().modbus.port, port);
  EmulatedLab second(EmulatedLabOptions{.modbus_port = port});
  EXPECT_THROW(second.start(), std::runtime_error);
}

// Custom channels: one register per chamber at scattered addresses with an inverted 4-20 mA-like
// signal; the lab's plant applies what the registers mean, not what a default map would.
TEST(EmulatedLab, CustomChannelScalingIsAppliedToThePlant) {
  std::vector<ModbusChannel> channels = {
      {.fma = 0, .chamber = 0, .address = 10, .raw_min = 4000, .raw_max = 800, .p_min_kpa = 0.0, .p_max_kpa = 200.0},
      {.fma = 0, .chamber = 1, .address = 12, .raw_min = 4000, .raw_max = 800, .p_min_kpa = 0.0, .p_max_kpa = 200.0},
      {.fma = 0, .chamber = 2, .address = 14, .raw_min = 4000, .raw_max = 800, .p_min_kpa = 0.0, .p_max_kpa = 200.0}};
  EmulatedLab lab(EmulatedLabOptions{.channels = channels});
  lab.start();
  EXPECT_EQ(lab.applied_kpa(0), (std::array<double, 3>{0.0, 0.0, 0.0})) << "before any write";
  ModbusConfig config = lab.lab_config().modbus;
  ModbusOutput output(config);
  output.start();
  ChamberPressures kpa{};
  kpa[0] = {150.0, 0.0, 40.0};
  // set() every millisecond while waiting, as a control loop would (the output's watchdog zeroes
  // the registers when set() stops).
  const auto applied_is_set = [&] {
    const std::array<double, 3> applied = lab.applied_kpa(0);
    for (int k = 0; k < 3; ++k)
      if (std::abs(applied[k] - kpa[0][k]) > half_step_kpa(channels[k])) return false;
    return true;
  };
  EXPECT_TRUE(wait_until([&] {
    output.set(kpa);
    return applied_is_set();
  }));
  const std::array<double, 3> applied = lab.applied_kpa(0);
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(applied[k], kpa[0][k], half_step_kpa(channels[k])) << k;
  EXPECT_EQ(lab.modbus().output(10), 1600) << "4000 + 150/200 (800 - 4000), the inverted scale";
  EXPECT_EQ(lab.modbus().output(11), 0) << "a gap register";
  // The regulator model follows: chamber 1 rises towards 150 kPa (20 ms lag, 3 bar/s slew),
  EXPECT_TRUE(wait_until([&] {
    output.set(kpa);
    return lab.chamber_kpa(0)[0] > 100.0;
  })) << lab.chamber_kpa(0)[0]
      << " kPa";
  // and the FMA bends far more than its own weight bends it (~0.1 rad).
  EXPECT_TRUE(wait_until([&] {
    output.set(kpa);
    return Eigen::AngleAxisd(lab.true_pose(0).rotation).angle() > 0.5;
  })) << Eigen::AngleAxisd(lab.true_pose(0).rotation).angle()
      << " rad";
  output.stop();
}

}  // namespace
}  // namespace softarm::hardware
