// Command-line parsing of `softarm simulate` and `softarm check-gains` (SPEC §5) into plain
// option structs. Parsing only checks what the arguments alone can tell (syntax, names, finite
// numbers, ranges); what needs the plant (reachability, the rest pose) is the caller's.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "control/params.hpp"
#include "control/path.hpp"
#include "control/types.hpp"

#ifndef SOFTARM_VERSION
#define SOFTARM_VERSION "0.1.0"  // keep in step with project() in CMakeLists.txt
#endif

namespace softarm::server {

inline constexpr const char* kVersion = SOFTARM_VERSION;
// What `simulate` runs when --duration is not given (SimulateOptions::duration_s == 0).
inline constexpr double kDefaultSimulateDuration_s = 30.0;
inline constexpr double kMaxSimulateDuration_s = 1e6;

// A bad command line; main prints "softarm: <what>" and exits 2.
class CliError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// --force T0,FX,FY,FZ[,DURATION]: a force on the tip from t0 for duration (else to the end).
struct ForceSpec {
  double t0_s = 0.0;
  control::Vec3 force_n = control::Vec3::Zero();
  std::optional<double> duration_s;
};

// --path sine,AXIS,AMPLITUDE_M,PERIOD_S | circle,PLANE,RADIUS_M,PERIOD_S |
// waypoints,FILE.csv[,linear|min-jerk]: a moving target (README "Moving setpoints").
struct PathSpec {
  control::PathKind kind = control::PathKind::kSine;
  int axis = 0;                 // sine: the axis; circle: the plane's first axis
  int axis_b = 2;               // circle: the plane's second axis
  double amplitude_m = 0.0;     // sine amplitude or circle radius
  double period_s = 1.0;
  std::string file;             // waypoints: CSV with header, columns t_s,x_m,y_m,z_m
  control::Interpolation interpolation = control::Interpolation::kLinear;
};

struct SimulateOptions {
  std::string preset = "paper-sim";
  control::EstimatorKind estimator = control::EstimatorKind::kIntegral;
  bool estimator_given = false;                  // --estimator on the line (overrides a plan's at 0 s)
  std::string rbfnn = "default";                 // "paper" or "default"
  std::optional<std::vector<double>> target;     // 1 value (x) or 3 (x, y, z), all finite
  std::map<std::string, double> gains;           // canonical names: kp, km, kv, alpha, ki
  double duration_s = 0.0;                       // 0 = the preset's default (caller decides)
  std::optional<ForceSpec> force;
  std::optional<PathSpec> path;                  // centred on target (or the rest pose)
  std::string out;                               // CSV file, empty = none
  std::string db;                                // also store the run as a trial here, empty = none
  std::string plot;                              // PNG figure of the run, empty = none
  std::string name;                              // the --db trial's name, empty = "simulate PRESET ESTIMATOR"
  std::optional<unsigned> seed;                  // tracker noise seed
  bool quiet = false;                            // no progress on stderr
  std::optional<control::MappingKind> mapping;
  std::string plan;                              // trial plan (JSON) to run, empty = none
  std::optional<bool> anti_windup;               // --anti-windup on|off; unset: the preset's
  std::optional<bool> shaping;                   // --shaping on|off; unset: the preset's
  bool help = false;                             // -h/--help: print simulate_usage(), exit 0
};

// --shaping on|off (simulate, serve; reference shaping, Preset::shaping).
bool parse_on_off(const std::string& flag, const std::string& value);

struct CheckGainsOptions {
  std::string preset = "paper-sim";
  std::map<std::string, double> gains;
  bool help = false;
};

// softarm serve (SPEC §5).
struct ServeOptions {
  std::string preset = "fma-2";
  std::string plant = "sim";                     // "sim" | "hardware"
  std::string config;                            // hardware configuration (lab.json)
  std::string listen_host = "127.0.0.1";
  unsigned short listen_port = 8080;             // 0 = any free port (printed)
  std::string db = "softarm.db";
  std::string token;                             // empty = generate one and print it
  double time_scale = 1.0;                       // sim only
  std::string web_root;                          // empty = the repository's web/ next to the binary's source
  double min_free_mb = 64.0;                     // free space the database's disk must keep (MiB)
  std::vector<std::string> allow_hosts;          // more Host header names to accept (--allow-host a,b)
  std::optional<bool> shaping;                   // --shaping on|off; unset: the preset's
  bool help = false;
};

// softarm figure (server/trial_figure.hpp): trials stored by `simulate --db` or `serve`, overlaid.
struct FigureOptions {
  std::string db;                                // required; must exist (never created)
  std::vector<std::int64_t> trials;              // required, 1 .. kMaxComparedTrials ids, no repeats
  std::string out;                               // required: the PNG written
  std::string title;                             // empty: "trials A, B and C" (one trial: its name)
  std::optional<int> width_px;                   // default kDefaultPlotWidth_px
  std::optional<int> height_px;                  // default kDefaultPlotHeight_px
  std::string signals;                           // empty: tip,u (PlotOptions' default)
  bool help = false;
};

// softarm emulate (server/emulate.hpp).
struct EmulateOptions {
  std::string preset = "fma-2";
  std::string tracker = "ndi";                       // "ndi" | "igtl"
  int modbus_port = 0;                               // 0: any free port
  std::string config_out = "lab-emulated.json";
  double noise_mm = 0.0;
  bool help = false;
};

// `args` are the arguments after the subcommand. Throws CliError naming the problem.
SimulateOptions parse_simulate(const std::vector<std::string>& args);
CheckGainsOptions parse_check_gains(const std::vector<std::string>& args);
ServeOptions parse_serve(const std::vector<std::string>& args);
EmulateOptions parse_emulate(const std::vector<std::string>& args);
FigureOptions parse_figure(const std::vector<std::string>& args);

// The waypoints of a CSV file: a header row, then t_s,x_m,y_m,z_m per line (blank lines
// skipped). Throws CliError naming the line. Checked as Path::waypoints checks them.
std::vector<control::Waypoint> read_waypoints_csv(const std::string& file);

// "kp=0.3,kI=4" -> {kp: 0.3, ki: 4}. Names are case-insensitive (kI == ki); values finite and
// >= 0, km > 0. Throws CliError.
std::map<std::string, double> parse_gains(const std::string& text);

// base with the named gains replaced; throws CliError for a name that is not a gain.
control::Gains apply_gains(control::Gains base, const std::map<std::string, double>& gains);

std::string usage();              // the overview: subcommands
std::string simulate_usage();
std::string check_gains_usage();
std::string serve_usage();
std::string figure_usage();

}  // namespace softarm::server
