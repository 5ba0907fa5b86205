#include "server/emulate.hpp"

#include <fstream>
#include <iostream>

#include "control/presets.hpp"
#include "hardware/emulated_lab.hpp"
#include "hardware/sim_plant.hpp"
#include "server/lab_config.hpp"
#include "server/serve.hpp"

namespace softarm::server {

std::string emulate_usage() {
  return "usage: softarm emulate [options]\n"
         "\n"
         "Emulates the lab's devices, backed by the simulated plant in real time: an NDI tracker on a\n"
         "pseudo-terminal (or an OpenIGTLink server like PLUS) and a Modbus TCP analog-output module.\n"
         "Writes the lab.json that points the real drivers at them; then run\n"
         "  softarm serve --plant hardware --preset P --config FILE\n"
         "Stops on Ctrl-C.\n"
         "\n"
         "options:\n"
         "  --preset P            fma-1 | fma-2 (default: fma-2)\n"
         "  --tracker ndi|igtl    which tracker to emulate (default: ndi)\n"
         "  --modbus-port N       Modbus TCP port on 127.0.0.1 (default: 0, any free one)\n"
         "  --write-config FILE   where to write lab.json (default: lab-emulated.json)\n"
         "  --noise-mm S          tracker position noise, standard deviation per axis (default: 0)\n"
         "  -h, --help            this text\n";
}

int run_emulate(const EmulateOptions& options) {
  const control::Preset preset = *control::find_preset(options.preset);
  StopSignals stop_signals;  // before any thread starts

  hardware::EmulatedLabOptions lab_options;
  lab_options.preset = options.preset;
  lab_options.tracker = options.tracker == "igtl" ? hardware::TrackerKind::kIgtl : hardware::TrackerKind::kNdi;
  lab_options.modbus_port = options.modbus_port;
  lab_options.position_noise_mm = options.noise_mm;
  hardware::EmulatedLab lab(lab_options);
  lab.start();
  const hardware::LabConfig config = lab.lab_config();
  {
    std::ofstream out(options.config_out);
    out << lab_config_json(config).dump(2) << '\n';
    if (!out) throw std::runtime_error("cannot write " + options.config_out);
  }
  std::cout << "softarm emulate: " << preset.name << " on the simulated plant, in real time\n"
            << "  tracker: "
            << (config.tracker == hardware::TrackerKind::kNdi
                    ? "NDI Combined API on " + config.ndi.device
                    : "OpenIGTLink on " + config.igtl.host + ":" + std::to_string(config.igtl.port))
            << "\n  pressure outputs: Modbus TCP on " << config.modbus.host << ":" << config.modbus.port
            << ", its own watchdog at register " << hardware::EmulatedLab::kWatchdogRegister << " ("
            << hardware::EmulatedLab::kWatchdogUnitMs << " ms counts), safe values from register "
            << hardware::EmulatedLab::kSafeValuesRegister << "\n"
            << "  config: " << options.config_out << "\n"
            << "run: softarm serve --plant hardware --preset " << preset.name << " --config " << options.config_out
            << std::endl;
  stop_signals.wait();
  std::cout << "softarm emulate: stopping" << std::endl;
  lab.stop();
  hardware::report_mujoco_warnings(stderr);  // the physics thread's MuJoCo warnings, recorded by the hook
  return 0;
}

}  // namespace softarm::server
