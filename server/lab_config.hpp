// lab.json, the hardware configuration of `softarm serve --plant hardware --config FILE`
// (format: README, "Hardware"; example: docs/lab.example.json). Every field is checked: unknown
// fields, wrong types and out-of-range values are refused with the field's path in the message.
#pragma once

#include <filesystem>
#include <stdexcept>
#include <string>

#include "control/params.hpp"
#include "hardware/lab_config.hpp"
#include "server/api.hpp"

namespace softarm::server {

class LabConfigError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// fmas: the preset's FMA count (tools and channels must cover every FMA). safety: what a `safety`
// section starts from (hardware::default_safety of the preset), so the fields it leaves out keep
// the preset's limits.
hardware::LabConfig parse_lab_config(const Json& json, int fmas, const hardware::SafetyLimits& safety = {});
hardware::LabConfig read_lab_config(const std::filesystem::path& path, int fmas,
                                    const hardware::SafetyLimits& safety = {});
// The JSON form of a config (what `softarm emulate --write-config` writes); parse_lab_config of
// it gives the config back.
Json lab_config_json(const hardware::LabConfig& config);

}  // namespace softarm::server
