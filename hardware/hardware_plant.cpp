#include "hardware/hardware_plant.hpp"

#include <stdexcept>

#include "hardware/igtl_tracker.hpp"
#include "hardware/modbus_output.hpp"
#include "hardware/ndi_tracker.hpp"

namespace softarm::hardware {

HardwarePlant::HardwarePlant(int fmas, const Calibration& calibration, std::unique_ptr<Tracker> tracker,
                             std::unique_ptr<PressureOutput> output, double tracker_latency_s)
    : fmas_(fmas),
      calibration_(calibration),
      tracker_latency_s_(tracker_latency_s),
      tracker_(std::move(tracker)),
      output_(std::move(output)) {
  if (fmas_ < 1 || fmas_ > control::kMaxFmas) throw std::invalid_argument("hardware plant: 1 or 2 FMAs");
  if (!tracker_ || !output_) throw std::invalid_argument("hardware plant: needs a tracker and pressure outputs");
}

HardwarePlant::~HardwarePlant() { deactivate(); }

void HardwarePlant::activate() {
  output_->start();
  try {
    tracker_->start();
  } catch (...) {
    output_->stop();
    throw;
  }
  have_frame_ = false;
  activated_ = SteadyClock::now();
}

void HardwarePlant::deactivate() noexcept {
  output_->vent();
  output_->stop();
  tracker_->stop();
}

PlantStatus HardwarePlant::read(Seconds now, Seconds period, control::Measurement& out) noexcept {
  out.t_s = now.count();
  out.period_s = period.count();
  out.fmas = fmas_;
  out.fresh = false;
  out.has_true_tip = false;
  if (tracker_->latest(frame_) && frame_.sequence != last_sequence_) {
    last_sequence_ = frame_.sequence;
    bool complete = frame_.tools >= fmas_;
    for (int j = 0; j < fmas_ && complete; ++j) complete = frame_.tool[j].status == ToolStatus::kOk;
    if (complete) {
      for (int j = 0; j < fmas_; ++j) {
        const ToolPose& t = frame_.tool[j];
        tip_[j].position_m = calibration_.rotation * (t.position_mm / 1000.0) + calibration_.translation_m;
        tip_[j].rotation = calibration_.rotation * (t.rotation * calibration_.tool_to_tip[j]).toRotationMatrix();
      }
      frame_received_ = frame_.received;
      have_frame_ = true;
      out.fresh = true;
    }
  }
  out.frame_age_s =
      std::chrono::duration<double>(SteadyClock::now() - (have_frame_ ? frame_received_ : activated_)).count() +
      (have_frame_ ? tracker_latency_s_ : 0.0);
  out.tip = tip_;
  ChamberPressures back{};
  if (output_->readback(back)) out.pressure_kpa = back;
  if (tracker_->health() == DeviceHealth::kFailed) return PlantStatus::kFault;
  return have_frame_ ? PlantStatus::kOk : PlantStatus::kStale;
}

PlantStatus HardwarePlant::write(Seconds, Seconds, const control::Command& cmd) noexcept {
  // A passing error (one late reply, a link made again) is the driver's to retry; only a
  // sustained loss is an actuator fault.
  if (output_->failed(SteadyClock::now())) {
    output_->vent();
    return PlantStatus::kFault;
  }
  ChamberPressures kpa{};
  for (int j = 0; j < fmas_; ++j) kpa[j] = cmd.fma[j].pressure_kpa;
  output_->set(kpa);
  return PlantStatus::kOk;
}

std::unique_ptr<HardwarePlant> make_hardware_plant(const LabConfig& config, int fmas) {
  std::unique_ptr<Tracker> tracker;
  if (config.tracker == TrackerKind::kNdi)
    tracker = std::make_unique<NdiTracker>(config.ndi);
  else
    tracker = std::make_unique<IgtlTracker>(config.igtl);
  return std::make_unique<HardwarePlant>(fmas, config.calibration, std::move(tracker),
                                         std::make_unique<ModbusOutput>(config.modbus), config.tracker_latency_s);
}

}  // namespace softarm::hardware
