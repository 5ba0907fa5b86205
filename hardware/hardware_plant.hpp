// The lab plant behind the Plant boundary: a Tracker for the tip poses (tool i on FMA i's tip)
// and PressureOutputs for the chambers, each on its own I/O thread. read() takes the newest
// tracker frame in which every FMA's tool was seen, maps it into the base frame with the
// calibration, and reports its age; write() hands the chamber pressures to the outputs. Faults
// (a failed tracker, an actuator error) come back as kFault; the safety layer (hardware/
// safety.hpp) above it turns ages and faults into hold, vent and `fault`.
#pragma once

#include <memory>

#include "hardware/drivers.hpp"
#include "hardware/lab_config.hpp"
#include "hardware/plant.hpp"

namespace softarm::hardware {

class HardwarePlant final : public Plant {
 public:
  // fmas: the preset's FMA count (the tracker must give at least that many tools).
  HardwarePlant(int fmas, const Calibration& calibration, std::unique_ptr<Tracker> tracker,
                std::unique_ptr<PressureOutput> output, double tracker_latency_s = 0.0);
  ~HardwarePlant() override;

  // Starts the outputs (at zero) first, then the tracker; throws DeviceError naming the device.
  void activate() override;
  // Vents, then stops both.
  void deactivate() noexcept override;
  // kStale until a frame with every FMA's tool has arrived; kFault once the tracker failed.
  // frame_age_s: since that frame was received (before the first: since activate()).
  PlantStatus read(Seconds now, Seconds period, control::Measurement& out) noexcept override;
  // kFault once the outputs have failed (PressureOutput::failed: a sustained loss, not one error).
  PlantStatus write(Seconds now, Seconds period, const control::Command& cmd) noexcept override;
  std::string name() const override { return "hardware"; }

  Tracker& tracker() noexcept { return *tracker_; }
  PressureOutput& output() noexcept { return *output_; }

 private:
  int fmas_;
  Calibration calibration_;
  double tracker_latency_s_ = 0.0;
  std::unique_ptr<Tracker> tracker_;
  std::unique_ptr<PressureOutput> output_;
  TrackerFrame frame_{};                                // scratch for latest()
  std::array<control::Pose, control::kMaxFmas> tip_{};  // newest complete frame, base frame
  bool have_frame_ = false;
  std::uint64_t last_sequence_ = 0;
  SteadyClock::time_point frame_received_{};
  SteadyClock::time_point activated_{};
};

// The drivers a LabConfig names, wrapped in a HardwarePlant (not started).
std::unique_ptr<HardwarePlant> make_hardware_plant(const LabConfig& config, int fmas);

}  // namespace softarm::hardware
