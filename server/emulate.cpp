#include "server/emulate.hpp"

#include <pthread.h>
#include <signal.h>

#include <fstream>
#include <iostream>

#include "control/presets.hpp"
#include "hardware/emulated_lab.hpp"
#include "server/cli.hpp"
#include "server/lab_config.hpp"

namespace softarm::server {

EmulateOptions parse_emulate(const std::vector<std::string>& args) {
  EmulateOptions o;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& flag = args[i];
    if (flag == "-h" || flag == "--help") {
      o.help = true;
      continue;
    }
    if (i + 1 >= args.size()) throw CliError(flag + " needs a value (see softarm emulate --help)");
    const std::string& value = args[++i];
    if (flag == "--preset") {
      if (!control::find_preset(value)) throw CliError("unknown preset '" + value + "'");
      o.preset = value;
    } else if (flag == "--tracker") {
      if (value != "ndi" && value != "igtl") throw CliError("--tracker must be ndi or igtl, not '" + value + "'");
      o.tracker = value;
    } else if (flag == "--modbus-port") {
      try {
        std::size_t used = 0;
        o.modbus_port = std::stoi(value, &used);
        if (used != value.size() || o.modbus_port < 0 || o.modbus_port > 65535) throw std::invalid_argument("range");
      } catch (const std::exception&) {
        throw CliError("--modbus-port must be a port number (0 for any free one), not '" + value + "'");
      }
    } else if (flag == "--write-config") {
      o.config_out = value;
    } else if (flag == "--noise-mm") {
      try {
        o.noise_mm = std::stod(value);
      } catch (const std::exception&) {
        o.noise_mm = -1.0;
      }
      if (!(o.noise_mm >= 0.0) || o.noise_mm > 10.0) throw CliError("--noise-mm must be in [0, 10], not '" + value + "'");
    } else {
      throw CliError("unknown option '" + flag + "' for emulate (see softarm emulate --help)");
    }
  }
  return o;
}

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
  if (!preset.plant.regulator.enabled)
    throw CliError("preset " + preset.name + " has no chambers to drive; emulate fma-1 or fma-2");
  sigset_t stop_signals;
  sigemptyset(&stop_signals);
  sigaddset(&stop_signals, SIGINT);
  sigaddset(&stop_signals, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &stop_signals, nullptr);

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
            << (config.tracker == hardware::TrackerKind::kNdi ? "NDI Combined API on " + config.ndi.device
                                                               : "OpenIGTLink on " + config.igtl.host + ":" +
                                                                     std::to_string(config.igtl.port))
            << "\n  pressure outputs: Modbus TCP on " << config.modbus.host << ":" << config.modbus.port << "\n"
            << "  config: " << options.config_out << "\n"
            << "run: softarm serve --plant hardware --preset " << preset.name << " --config " << options.config_out
            << std::endl;
  int signal = 0;
  sigwait(&stop_signals, &signal);
  std::cout << "softarm emulate: stopping" << std::endl;
  lab.stop();
  return 0;
}

}  // namespace softarm::server
