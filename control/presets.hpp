// The named presets of SPEC §3: paper-sim, fma-1, fma-2. Every value and its source is in
// presets.cpp, the one place physical values are set.
#pragma once

#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "control/params.hpp"

namespace softarm::control {

std::optional<Preset> find_preset(std::string_view name);
std::vector<std::string> preset_names();

}  // namespace softarm::control
