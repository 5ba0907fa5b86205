// softarm: the command-line entry point. Exit status: 0 success, 1 a failed run or check (or an
// error while running), 2 a bad command line.
#include <exception>
#include <iostream>
#include <optional>
#include <string>
#include <vector>

#include "control/presets.hpp"
#include "control/stability.hpp"
#include "server/cli.hpp"
#include "server/emulate.hpp"
#include "server/export_command.hpp"
#include "server/json_out.hpp"
#include "server/serve.hpp"
#include "server/simulation.hpp"
#include "server/sweep_command.hpp"
#include "server/trial_figure.hpp"
#include "server/tune.hpp"

namespace softarm::server {
namespace {

constexpr const char* kCommands =
    "serve, simulate, check-gains, emulate, figure, export, sweep, sweep-merge, tune, help, --version";

int simulate(const std::vector<std::string>& args) {
  const SimulateOptions options = parse_simulate(args);
  if (options.help) {
    std::cout << simulate_usage();
    return 0;
  }
  return run_simulate(options);
}

int check_gains(const std::vector<std::string>& args) {
  const CheckGainsOptions options = parse_check_gains(args);
  if (options.help) {
    std::cout << check_gains_usage();
    return 0;
  }
  const std::optional<control::Preset> preset = control::find_preset(options.preset);
  if (!preset) throw CliError("unknown preset '" + options.preset + "'");
  const control::Gains gains = apply_gains(preset->gains, options.gains);
  const control::StabilityReport report =
      control::stability_report(gains, preset->model, preset->sigma_min, preset->sigma_dot_max);

  const Json out = check_gains_to_json(*preset, gains, report);
  std::cout << out.dump() << std::endl;

  std::cerr << "stability report (20)/(23), preset " << preset->name << ": kp=" << gains.kp << " km=" << gains.km
            << " kv=" << gains.kv << " alpha=" << gains.alpha << " ki=" << gains.ki << "\n"
            << stability_report_table(report);
  return report.ok ? 0 : 1;
}

int help(const std::vector<std::string>& args) {
  if (args.empty()) {
    std::cout << usage();
  } else if (args[0] == "simulate") {
    std::cout << simulate_usage();
  } else if (args[0] == "check-gains") {
    std::cout << check_gains_usage();
  } else if (args[0] == "serve") {
    std::cout << serve_usage();
  } else if (args[0] == "emulate") {
    std::cout << emulate_usage();
  } else if (args[0] == "figure") {
    std::cout << figure_usage();
  } else if (args[0] == "export") {
    std::cout << export_usage();
  } else if (args[0] == "sweep") {
    std::cout << sweep_usage();
  } else if (args[0] == "sweep-merge") {
    std::cout << sweep_merge_usage();
  } else if (args[0] == "tune") {
    std::cout << tune_usage();
  } else {
    throw CliError("no help for unknown command '" + args[0] + "'; commands: " + kCommands);
  }
  return 0;
}

int dispatch(const std::vector<std::string>& args) {
  if (args.empty()) {
    std::cerr << usage();
    return 2;
  }
  const std::string& command = args[0];
  const std::vector<std::string> rest(args.begin() + 1, args.end());
  if (command == "simulate") return simulate(rest);
  if (command == "check-gains") return check_gains(rest);
  if (command == "emulate") {
    const EmulateOptions options = parse_emulate(rest);
    if (options.help) {
      std::cout << emulate_usage();
      return 0;
    }
    return run_emulate(options);
  }
  if (command == "figure") {
    const FigureOptions options = parse_figure(rest);
    if (options.help) {
      std::cout << figure_usage();
      return 0;
    }
    return run_figure(options);
  }
  if (command == "export") {
    const ExportOptions options = parse_export(rest);
    if (options.help) {
      std::cout << export_usage();
      return 0;
    }
    return run_export(options);
  }
  if (command == "sweep") {
    const SweepOptions options = parse_sweep(rest);
    if (options.help) {
      std::cout << sweep_usage();
      return 0;
    }
    return run_sweep_command(options);
  }
  if (command == "sweep-merge") {
    const SweepMergeOptions options = parse_sweep_merge(rest);
    if (options.help) {
      std::cout << sweep_merge_usage();
      return 0;
    }
    return run_sweep_merge(options);
  }
  if (command == "tune") {
    const TuneOptions options = parse_tune(rest);
    if (options.help) {
      std::cout << tune_usage();
      return 0;
    }
    return run_tune_command(options);
  }
  if (command == "help" || command == "-h" || command == "--help") return help(rest);
  if (command == "--version" || command == "version") {
    std::cout << "softarm " << kVersion << '\n';
    return 0;
  }
  if (command == "serve") {
    const ServeOptions options = parse_serve(rest);
    if (options.help) {
      std::cout << serve_usage();
      return 0;
    }
    return run_serve(options);
  }
  throw CliError("unknown command '" + command + "'; commands: " + kCommands);
}

}  // namespace
}  // namespace softarm::server

int main(int argc, char** argv) {
  const std::vector<std::string> args(argv + 1, argv + argc);
  try {
    return softarm::server::dispatch(args);
  } catch (const softarm::server::CliError& e) {
    std::cerr << "softarm: " << e.what() << '\n';
    return 2;
  } catch (const softarm::server::UnreachableTarget& e) {
    // A target outside the workspace is a bad argument like any other.
    std::cerr << "softarm: " << e.what() << '\n';
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "softarm: " << e.what() << '\n';
    return 1;
  }
}
