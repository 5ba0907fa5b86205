// `softarm emulate`: the lab's devices without the lab (SPEC §8). Starts an NDI tracker (on a
// pseudo-terminal) or OpenIGTLink emulator and a Modbus TCP output emulator, backed by the
// simulated plant of a preset in real time, writes the lab.json that points the real drivers at
// them, and runs until SIGINT/SIGTERM. `softarm serve --plant hardware --config FILE` then
// closes the loop through the real drivers.
#pragma once

#include <string>
#include <vector>

namespace softarm::server {

struct EmulateOptions {
  std::string preset = "fma-2";
  std::string tracker = "ndi";                       // "ndi" | "igtl"
  int modbus_port = 0;                               // 0: any free port
  std::string config_out = "lab-emulated.json";
  double noise_mm = 0.0;
  bool help = false;
};

// Throws CliError (server/cli.hpp) for a bad command line.
EmulateOptions parse_emulate(const std::vector<std::string>& args);
std::string emulate_usage();
int run_emulate(const EmulateOptions& options);

}  // namespace softarm::server
