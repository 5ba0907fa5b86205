// lab.json (server/lab_config.hpp) from text: each input is the file read_lab_config reads (an
// in-memory file, by its /proc/self/fd path), for a one- and a two-FMA preset with the preset's
// safety limits. Beyond
// memory and UB: a mistake is a LabConfigError (any other exception escapes and is a finding);
// a config it accepts is one the drivers accept too (their constructors check without I/O),
// its pressure scaling is finite over every register value, and lab_config_json of it parses
// back to the same JSON.
#include <sys/mman.h>
#include <unistd.h>

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string>

#include "control/presets.hpp"
#include "hardware/igtl_tracker.hpp"
#include "hardware/modbus_output.hpp"
#include "hardware/ndi_tracker.hpp"
#include "hardware/safety.hpp"
#include "server/lab_config.hpp"
#include "tests/fuzz/fuzz_check.hpp"

namespace {

using namespace softarm;
using server::Json;

void check_accepted(const hardware::LabConfig& config, int fmas, const hardware::SafetyLimits& safety) {
  if (config.tracker == hardware::TrackerKind::kNdi) {
    hardware::NdiTracker tracker(config.ndi);
  } else {
    hardware::IgtlTracker tracker(config.igtl);
  }
  hardware::ModbusOutput output(config.modbus);
  for (const hardware::ModbusChannel& channel : config.modbus.channels) {
    for (const int raw : {0, channel.raw_min, channel.raw_max, 0xFFFF}) {
      FUZZ_CHECK(std::isfinite(hardware::kpa_from_raw(channel, static_cast<std::uint16_t>(raw))));
    }
  }
  const Json json = server::lab_config_json(config);
  const Json again = server::lab_config_json(server::parse_lab_config(json, fmas, safety));
  FUZZ_CHECK(again == json);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  static const control::Preset fma1 = *control::find_preset("fma-1");
  static const control::Preset fma2 = *control::find_preset("fma-2");
  static const int fd = ::memfd_create("lab.json", MFD_CLOEXEC);
  static const std::string path = "/proc/self/fd/" + std::to_string(fd);
  FUZZ_CHECK(fd >= 0 && ::ftruncate(fd, 0) == 0);
  FUZZ_CHECK(::pwrite(fd, data, size, 0) == static_cast<ssize_t>(size));
  for (const control::Preset* preset : {&fma1, &fma2}) {
    const hardware::SafetyLimits safety = hardware::default_safety(*preset);
    hardware::LabConfig config;
    try {
      config = server::read_lab_config(path, preset->fmas, safety);
    } catch (const server::LabConfigError&) {
      continue;
    }
    check_accepted(config, preset->fmas, safety);
  }
  return 0;
}
