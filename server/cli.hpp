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
#include "server/version.hpp"

namespace softarm::server {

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
  int axis = 0;              // sine: the axis; circle: the plane's first axis
  int axis_b = 2;            // circle: the plane's second axis
  double amplitude_m = 0.0;  // sine amplitude or circle radius
  double period_s = 1.0;
  std::string file;  // waypoints: CSV with header, columns t_s,x_m,y_m,z_m
  control::Interpolation interpolation = control::Interpolation::kLinear;
};

struct SimulateOptions {
  std::string preset = "paper-sim";
  control::EstimatorKind estimator = control::EstimatorKind::kIntegral;
  bool estimator_given = false;               // --estimator on the line (overrides a plan's at 0 s)
  std::string rbfnn = "default";              // "paper" or "default"
  std::optional<std::vector<double>> target;  // 1 value (x) or 3 (x, y, z), all finite
  std::map<std::string, double> gains;        // canonical names: kp, km, kv, alpha, ki
  double duration_s = 0.0;                    // 0 = the preset's default (caller decides)
  std::optional<ForceSpec> force;
  std::optional<PathSpec> path;  // centred on target (or the rest pose)
  std::string out;               // CSV file, empty = none
  std::string db;                // also store the run as a trial here, empty = none
  std::string mcap;              // also write the run as MCAP here, empty = none
  std::string plot;              // PNG figure of the run, empty = none
  std::string name;              // the --db trial's name, empty = "simulate PRESET ESTIMATOR"
  std::optional<unsigned> seed;  // tracker noise seed
  bool quiet = false;            // no progress on stderr
  std::optional<control::MappingKind> mapping;
  std::string plan;                 // trial plan (JSON) to run, empty = none
  std::optional<bool> anti_windup;  // --anti-windup on|off; unset: the preset's
  std::optional<bool> shaping;      // --shaping on|off; unset: the preset's
  bool help = false;                // -h/--help: print simulate_usage(), exit 0
};

// --shaping on|off (simulate, serve; reference shaping, Preset::shaping).
bool parse_on_off(const std::string& flag, const std::string& value);

struct CheckGainsOptions {
  std::string preset = "paper-sim";
  std::map<std::string, double> gains;
  bool help = false;
};

inline constexpr int kDefaultTuneBudgetRuns = 120;
inline constexpr int kMaxTuneBudgetRuns = 100000;

// Cost of one run, in seconds: settle time to the band (a miss: the run's duration plus
// miss_penalty_s), plus overshoot_s_per_pct per % of overshoot, plus effort_s times the run's
// effort (integral of u^2) relative to the preset gains' effort on the same run. A candidate's
// cost is the mean over the scenario's runs; a faulting run makes it infinite.
struct TuneWeights {
  double miss_penalty_s = 10.0;
  double overshoot_s_per_pct = 0.05;  // 10 % overshoot costs 0.5 s
  double effort_s = 0.5;              // twice the preset's effort costs 0.5 s more than it
};

// softarm tune (server/tune.hpp, README "Tune").
struct TuneOptions {
  std::string preset;  // required unless --plan names it
  control::EstimatorKind estimator = control::EstimatorKind::kIntegral;
  bool estimator_given = false;         // overrides a plan's estimator at 0 s
  std::string targets;                  // CSV x_m,y_m,z_m; empty: the preset's default set
  std::string plan;                     // trial plan JSON; not with --targets or --duration
  double duration_s = 0.0;              // per run; 0: the preset's default
  int jobs = 0;                         // 0: all cores
  int budget = kDefaultTuneBudgetRuns;  // closed-loop runs in all
  std::string out;                      // DIR for tune.json and tune.png, empty = none
  unsigned seed = 1;                    // of the search's sample
  TuneWeights weights;
  bool quiet = false;
  bool help = false;
};

// softarm serve (SPEC §5).
struct ServeOptions {
  std::string preset = "fma-2";
  std::string plant = "sim";  // "sim" | "hardware"
  std::string config;         // hardware configuration (lab.json)
  std::string listen_host = "127.0.0.1";
  unsigned short listen_port = 8080;  // 0 = any free port (printed)
  std::string db = "softarm.db";
  std::string token;                     // empty = generate one and print it
  double time_scale = 1.0;               // sim only
  std::string web_root;                  // empty = the repository's web/ next to the binary's source
  double min_free_mb = 64.0;             // free space the database's disk must keep (MiB)
  std::vector<std::string> allow_hosts;  // more Host header names to accept (--allow-host a,b)
  std::optional<bool> shaping;           // --shaping on|off; unset: the preset's
  bool help = false;
};

// softarm figure (server/trial_figure.hpp): trials stored by `simulate --db` or `serve`, overlaid.
struct FigureOptions {
  std::string db;                    // required; must exist (never created)
  std::vector<std::int64_t> trials;  // required, 1 .. kMaxComparedTrials ids, no repeats
  std::string out;                   // required: the PNG written
  std::string title;                 // empty: "trials A, B and C" (one trial: its name)
  std::optional<int> width_px;       // default kDefaultPlotWidth_px
  std::optional<int> height_px;      // default kDefaultPlotHeight_px
  std::string signals;               // empty: tip,u (PlotOptions' default)
  bool help = false;
};

// softarm export (server/export_command.hpp): one stored trial to files. At least one of mcap,
// csv, json.
struct ExportOptions {
  std::string db;          // required; must exist (never created)
  std::int64_t trial = 0;  // required
  std::string mcap;        // the trial as MCAP (as GET .../trial.mcap)
  std::string csv;         // as GET .../samples.csv
  std::string json;        // as GET .../samples.json
  bool quiet = false;      // no progress on stderr
  bool help = false;
};

// softarm emulate (server/emulate.hpp).
struct EmulateOptions {
  std::string preset = "fma-2";
  std::string tracker = "ndi";  // "ndi" | "igtl"
  int modbus_port = 0;          // 0: any free port
  std::string config_out = "lab-emulated.json";
  double noise_mm = 0.0;
  bool help = false;
};

// softarm sweep (server/sweep_command.hpp): many closed-loop runs, README "Sweeps".
struct SweepEstimator {
  std::string label;  // as written: "integral", "rbfnn:paper", ...
  control::EstimatorKind kind = control::EstimatorKind::kIntegral;
  std::optional<std::string> rbfnn_set;  // "paper" | "default"; unset: the preset's default
};

// --grid: one axis per joint variable the preset regulates (theta1, phi1, theta2; theta and phi
// name theta1 and phi1), each a list of values or A:B:N (N evenly spaced from A to B).
struct GridAxis {
  std::string name;  // canonical: theta1, phi1, theta2
  std::vector<double> values_rad;
};

struct SweepOptions {
  std::string preset;                                // required
  std::vector<SweepEstimator> estimators;            // required, no repeats
  std::string targets;                               // CSV with columns x_m,y_m,z_m (or --grid)
  std::vector<GridAxis> grid;                        // in the order given: the first is the outermost
  std::vector<std::map<std::string, double>> gains;  // gain sets (';'-separated); empty: the preset's
  std::optional<ForceSpec> force;
  double duration_s = 0.0;  // 0: kDefaultSweepDuration_s
  int jobs = 0;             // 0: all cores
  std::string out;          // CSV file, empty = none
  std::string plot;         // directory for the heatmaps and summary.json
  int shard_index = 0;      // --shard I/N, 0-based
  int shard_count = 1;
  std::string emit_slurm;  // write a Slurm script for --shards N and exit
  int shards = 0;          // --shards N (with --emit-slurm)
  std::optional<control::MappingKind> mapping;
  std::optional<bool> anti_windup;  // --anti-windup on|off (default: the preset's)
  std::optional<bool> shaping;      // --shaping on|off (default: the preset's)
  std::optional<unsigned> seed;
  bool quiet = false;
  bool help = false;
  std::vector<std::string> args;  // the command line as given (for --emit-slurm)
};
inline constexpr double kDefaultSweepDuration_s = 12.0;

// softarm sweep-merge OUT.csv IN.csv...: shard CSVs back into one, in run-index order.
struct SweepMergeOptions {
  std::string out;
  std::vector<std::string> inputs;
  std::optional<std::size_t> runs;  // --runs N: the full sweep's run count
  bool help = false;
};

// `args` are the arguments after the subcommand. Throws CliError naming the problem.
SimulateOptions parse_simulate(const std::vector<std::string>& args);
CheckGainsOptions parse_check_gains(const std::vector<std::string>& args);
ServeOptions parse_serve(const std::vector<std::string>& args);
EmulateOptions parse_emulate(const std::vector<std::string>& args);
FigureOptions parse_figure(const std::vector<std::string>& args);
ExportOptions parse_export(const std::vector<std::string>& args);
SweepOptions parse_sweep(const std::vector<std::string>& args);
SweepMergeOptions parse_sweep_merge(const std::vector<std::string>& args);
TuneOptions parse_tune(const std::vector<std::string>& args);

// The waypoints of a CSV file: a header row, then t_s,x_m,y_m,z_m per line (blank lines
// skipped). Throws CliError naming the line. Checked as Path::waypoints checks them.
std::vector<control::Waypoint> read_waypoints_csv(const std::string& file);

// The targets of a CSV file: a header naming x_m, y_m and z_m (any order, other columns
// ignored), then one target per line (blank lines skipped). Throws CliError naming the line.
std::vector<control::Vec3> read_targets_csv(const std::string& file);

// "kp=0.2,ki=5;kp=0.3" -> two gain sets, each as parse_gains. Throws CliError.
std::vector<std::map<std::string, double>> parse_gain_sets(const std::string& text);

// "kp=0.3,kI=4" -> {kp: 0.3, ki: 4}. Names are case-insensitive (kI == ki); values finite and
// >= 0, km > 0. Throws CliError.
std::map<std::string, double> parse_gains(const std::string& text);

// base with the named gains replaced; throws CliError for a name that is not a gain.
control::Gains apply_gains(control::Gains base, const std::map<std::string, double>& gains);

std::string usage();  // the overview: subcommands
std::string simulate_usage();
std::string check_gains_usage();
std::string serve_usage();
std::string figure_usage();
std::string export_usage();
std::string sweep_usage();
std::string sweep_merge_usage();
std::string tune_usage();

}  // namespace softarm::server
