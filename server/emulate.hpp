// `softarm emulate`: the lab's devices without the lab (SPEC §8). Starts an NDI tracker (on a
// pseudo-terminal) or OpenIGTLink emulator and a Modbus TCP output emulator, backed by the
// simulated plant of a preset in real time, writes the lab.json that points the real drivers at
// them, and runs until SIGINT/SIGTERM. `softarm serve --plant hardware --config FILE` then
// closes the loop through the real drivers.
#pragma once

#include <string>

#include "server/cli.hpp"  // EmulateOptions, parse_emulate

namespace softarm::server {

std::string emulate_usage();
int run_emulate(const EmulateOptions& options);

}  // namespace softarm::server
