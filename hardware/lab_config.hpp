// What `softarm serve --plant hardware --config lab.json` drives (SPEC §8): which tracker driver
// and how its tools map to the FMAs, the tracker-to-base calibration, the pressure outputs and
// the safety limits. server/lab_config.cpp reads it from JSON (the format is in the README).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <optional>

#include "hardware/drivers.hpp"
#include "hardware/igtl_tracker.hpp"
#include "hardware/modbus_output.hpp"
#include "hardware/ndi_tracker.hpp"
#include "hardware/safety.hpp"

namespace softarm::hardware {

enum class TrackerKind : std::uint8_t { kNdi, kIgtl };

// p_base_m = rotation * (p_tracker_mm / 1000) + translation_m; tip rotation in the base frame =
// rotation * R_tool * tool_to_tip[i] (tool_to_tip: the tip frame in the sensor's frame, so that
// the unbent FMA reads the identity).
struct Calibration {
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();
  Eigen::Vector3d translation_m = Eigen::Vector3d::Zero();
  std::array<Eigen::Quaterniond, kMaxTools> tool_to_tip{Eigen::Quaterniond::Identity(), Eigen::Quaterniond::Identity(),
                                                        Eigen::Quaterniond::Identity(), Eigen::Quaterniond::Identity()};
};

struct LabConfig {
  TrackerKind tracker = TrackerKind::kNdi;
  NdiConfig ndi;    // tracker == kNdi
  IgtlConfig igtl;  // tracker == kIgtl
  ModbusConfig modbus;
  Calibration calibration;
  // Capture to receipt: how much older a frame is than when the driver got it (a real Aurora:
  // up to a 25 ms frame plus the serial transfer). Added to frame_age_s, which the regulator
  // uses to carry theta forward.
  double tracker_latency_s = 0.0;
  std::optional<SafetyLimits> safety;  // unset: the preset's pressure range, SPEC §8's times
};

}  // namespace softarm::hardware
