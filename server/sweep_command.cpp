#include "server/sweep_command.hpp"

#include <unistd.h>

#include <algorithm>
#include <charconv>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <sstream>

#include "control/kinematics.hpp"
#include "control/presets.hpp"
#include "hardware/sim_plant.hpp"
#include "server/plot.hpp"

namespace softarm::server {
namespace {

namespace fs = std::filesystem;
using control::Vec3;

// Shortest text that reads back as the same double; empty for NaN (and infinities, which no
// metric produces): "does not apply".
void put_number(std::string& out, double v) {
  if (!std::isfinite(v)) return;
  char buffer[32];
  const auto result = std::to_chars(buffer, buffer + sizeof buffer, v);
  out.append(buffer, result.ptr);
}

// RFC 4180: a field with a comma or quote is quoted, quotes doubled. Line breaks become spaces,
// so that every row is one line (sweep-merge reads lines).
void put_text(std::string& out, const std::string& text) {
  const bool quote = text.find_first_of(",\"") != std::string::npos;
  if (quote) out += '"';
  for (const char c : text) {
    if (c == '"') out += '"';
    out += c == '\n' || c == '\r' ? ' ' : c;
  }
  if (quote) out += '"';
}

std::vector<control::Gains> gain_sets(const control::Preset& preset, const SweepOptions& options) {
  std::vector<control::Gains> sets;
  for (const auto& set : options.gains) sets.push_back(apply_gains(preset.gains, set));
  if (sets.empty()) sets.push_back(preset.gains);
  return sets;
}

// The model's tip at a grid cell: the cell's joint variables, the preset's fixed plane for an FMA
// whose phi no observer regulates.
Vec3 grid_tip(const control::Preset& preset, const std::vector<GridAxis>& grid, const std::vector<double>& cell) {
  control::JointVars q;
  for (int j = 0; j < control::kMaxFmas; ++j)
    q.phi_rad[static_cast<std::size_t>(j)] = preset.fixed_phi_rad[static_cast<std::size_t>(j)];
  for (std::size_t a = 0; a < grid.size(); ++a) {
    const int fma = grid[a].name.back() - '1';
    if (grid[a].name.compare(0, 5, "theta") == 0)
      q.theta_rad[static_cast<std::size_t>(fma)] = cell[a];
    else
      q.phi_rad[static_cast<std::size_t>(fma)] = cell[a];
  }
  return control::tip_position(control::chain_model(preset), q);
}

std::string shard_text(const SweepOptions& o) {
  return std::to_string(o.shard_index) + "/" + std::to_string(o.shard_count);
}

double quantile(std::vector<double> v, double q) {
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  std::sort(v.begin(), v.end());
  // Linear between the closest ranks (numpy's default).
  const double pos = q * static_cast<double>(v.size() - 1);
  const auto lo = static_cast<std::size_t>(std::floor(pos));
  const std::size_t hi = std::min(lo + 1, v.size() - 1);
  return v[lo] + (v[hi] - v[lo]) * (pos - static_cast<double>(lo));
}

std::string file_label(const std::string& label) {
  std::string out;
  for (const char c : label) out += std::isalnum(static_cast<unsigned char>(c)) || c == '-' ? c : '_';
  return out;
}

std::string format_value(double v, int decimals) {
  std::ostringstream s;
  s.setf(std::ios::fixed);
  s.precision(decimals);
  s << v;
  return s.str();
}

// The heatmaps of --plot: per (estimator, gains set), rows the first grid axis with more than one
// value, columns the combinations of the others (a --targets sweep: one row over the target index).
void write_heatmaps(const SweepPlan& plan, const std::vector<SweepRun>& runs, const std::vector<SweepResult>& results,
                    const std::vector<SweepEstimator>& estimators, const fs::path& dir) {
  const std::size_t n_targets = plan.targets.size();
  std::size_t row_axis = 0;
  std::vector<std::size_t> column_axes;
  std::vector<std::size_t> sizes;
  for (const GridAxis& a : plan.grid) sizes.push_back(a.values_rad.size());
  if (!plan.grid.empty()) {
    for (std::size_t a = 0; a < plan.grid.size(); ++a)
      if (sizes[a] > 1) {
        row_axis = a;
        break;
      }
    for (std::size_t a = 0; a < plan.grid.size(); ++a)
      if (a != row_axis && sizes[a] > 1) column_axes.push_back(a);
  }
  // A target's grid position: its indexes along each axis (targets are the grid in row-major order).
  const auto axis_index = [&](std::size_t target, std::size_t axis) {
    std::size_t stride = 1;
    for (std::size_t a = axis + 1; a < sizes.size(); ++a) stride *= sizes[a];
    return (target / stride) % sizes[axis];
  };
  Heatmap base;
  std::size_t rows = 1;
  std::size_t columns = n_targets;
  if (plan.grid.empty()) {
    base.row_title = "";
    base.row_labels = {"all"};
    base.column_title = "target index";
    for (std::size_t t = 0; t < n_targets; ++t) base.column_labels.push_back(std::to_string(t));
  } else {
    const GridAxis& r = plan.grid[row_axis];
    rows = r.values_rad.size();
    base.row_title = r.name + " (rad)";
    for (double v : r.values_rad) base.row_labels.push_back(format_value(v, 2));
    columns = 1;
    std::string title;
    for (std::size_t a : column_axes) {
      columns *= sizes[a];
      title += (title.empty() ? "" : " / ") + plan.grid[a].name;
    }
    base.column_title = column_axes.empty() ? "" : title + " (rad)";
    for (std::size_t c = 0; c < columns; ++c) {
      std::string label;
      std::size_t rest = c;
      std::vector<std::string> parts(column_axes.size());
      for (std::size_t k = column_axes.size(); k-- > 0;) {
        parts[k] = format_value(plan.grid[column_axes[k]].values_rad[rest % sizes[column_axes[k]]], 2);
        rest /= sizes[column_axes[k]];
      }
      for (const std::string& p : parts) label += (label.empty() ? "" : "/") + p;
      base.column_labels.push_back(label.empty() ? "-" : label);
    }
  }
  base.value_title = "settle time to 1 mm (s)";
  for (std::size_t e = 0; e < estimators.size(); ++e) {
    for (std::size_t g = 0; g < plan.gains.size(); ++g) {
      Heatmap map = base;
      map.cells.assign(rows * columns, HeatmapCell{});
      map.title = plan.settings.preset.name + ", " + estimators[e].label +
                  (plan.gains.size() > 1 ? ", gains " + std::to_string(g) : "") + ": settle time to 1 mm (X: missed)";
      bool any = false;
      for (std::size_t i = 0; i < runs.size(); ++i) {
        const SweepRun& run = runs[i];
        if (run.estimator_label != estimators[e].label || static_cast<std::size_t>(std::max(0, run.gains_index)) != g)
          continue;
        const auto t = static_cast<std::size_t>(run.target_index);
        std::size_t row = 0;
        std::size_t column = t;
        if (!plan.grid.empty()) {
          row = axis_index(t, row_axis);
          column = 0;
          for (std::size_t a : column_axes) column = column * sizes[a] + axis_index(t, a);
        }
        HeatmapCell& cell = map.cells[row * columns + column];
        cell.kind = results[i].reached ? HeatmapCell::Kind::kValue : HeatmapCell::Kind::kMiss;
        cell.value = results[i].settle_s;
        any = true;
      }
      if (!any) continue;  // another shard's
      const std::string name = "settle_" + file_label(estimators[e].label) +
                               (plan.gains.size() > 1 ? "_gains" + std::to_string(g) : "") + ".png";
      std::vector<std::uint8_t> png;
      try {
        png = render_heatmap(map);
      } catch (const std::invalid_argument& failure) {
        // Thousands of targets leave no pixel per cell: the CSV and summary still stand.
        std::cerr << "sweep: --plot: no " << name << ": " << failure.what() << "\n";
        continue;
      }
      std::ofstream file(dir / name, std::ios::binary | std::ios::trunc);
      file.write(reinterpret_cast<const char*>(png.data()), static_cast<std::streamsize>(png.size()));
      if (!file) throw std::runtime_error("cannot write " + (dir / name).string());
    }
  }
}

// A word the shell passes through unchanged: single quotes, a quote inside as '\''.
std::string shell_quote(const std::string& word) {
  if (!word.empty() &&
      word.find_first_not_of("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_./=:,+%@") ==
          std::string::npos)
    return word;
  std::string out = "'";
  for (const char c : word) {
    if (c == '\'')
      out += "'\\''";
    else
      out += c;
  }
  return out + "'";
}

// The shard command lines of --emit-slurm: the sweep's own arguments without the ones that name
// the whole job, file names made absolute (the jobs run from the submit directory, but a user may
// move the script).
std::vector<std::string> shard_arguments(const SweepOptions& o) {
  std::vector<std::string> out;
  const std::vector<std::string>& a = o.args;
  for (std::size_t i = 0; i < a.size(); ++i) {
    const std::string name = a[i].substr(0, a[i].find('='));
    const bool inline_value = a[i].find('=') != std::string::npos && a[i].compare(0, 2, "--") == 0;
    const bool takes_value = name != "--quiet";
    std::string value;
    if (takes_value && !inline_value && i + 1 < a.size()) value = a[++i];
    if (inline_value) value = a[i].substr(a[i].find('=') + 1);
    if (name == "--emit-slurm" || name == "--shards" || name == "--out" || name == "--plot" || name == "--jobs" ||
        name == "--quiet")
      continue;
    if (name == "--targets") value = fs::absolute(value).string();
    out.push_back(name);
    out.push_back(value);
  }
  return out;
}

void write_slurm(const SweepOptions& o, std::size_t total_runs) {
  // The jobs run in the result's directory (their logs in slurm-logs/ there).
  const fs::path out_csv = fs::absolute(o.out);
  const std::string stem = out_csv.parent_path() / out_csv.stem();
  const std::string exe = fs::read_symlink("/proc/self/exe").string();
  std::string command = shell_quote(exe) + " sweep";
  for (const std::string& w : shard_arguments(o)) command += " " + shell_quote(w);
  std::ostringstream s;
  const int n = o.shards;
  s << "#!/bin/bash\n"
       "# softarm sweep as a Slurm array of "
    << n
    << " shards and a merge job that runs after all of them\n"
       "# succeeded (written by softarm sweep --emit-slurm). Submit with: bash "
    << fs::path(o.emit_slurm).filename().string()
    << "\n"
       "set -euo pipefail\n"
       "cd "
    << shell_quote(out_csv.parent_path().string())
    << "\n"
       "mkdir -p slurm-logs\n"
       "array_id=$(sbatch --parsable <<'SHARD'\n"
       "#!/bin/bash\n"
       "#SBATCH --job-name=softarm-sweep\n"
       "#SBATCH --array=0-"
    << n - 1
    << "\n"
       "#SBATCH --cpus-per-task=4\n"
       "#SBATCH --output=slurm-logs/sweep-%A_%a.out\n"
       "set -euo pipefail\n"
    << command << " --shard \"${SLURM_ARRAY_TASK_ID}/" << n << "\" --jobs \"${SLURM_CPUS_PER_TASK:-1}\" \\\n    --out "
    << shell_quote(stem + ".shard") << "\"${SLURM_ARRAY_TASK_ID}\""
    << ".csv\n"
    << "SHARD\n"
       ")\n"
       "array_id=${array_id%%;*}\n"
       "sbatch --dependency=afterok:\"${array_id}\" <<'MERGE'\n"
       "#!/bin/bash\n"
       "#SBATCH --job-name=softarm-sweep-merge\n"
       "#SBATCH --output=slurm-logs/sweep-merge-%j.out\n"
       "set -euo pipefail\n"
    << shell_quote(exe) << " sweep-merge " << shell_quote(out_csv.string());
  for (int i = 0; i < n; ++i) s << " " << shell_quote(stem + ".shard" + std::to_string(i) + ".csv");
  s << " --runs " << total_runs << "\nMERGE\n";
  std::ofstream file(o.emit_slurm, std::ios::binary | std::ios::trunc);
  if (!file) throw CliError("cannot write '" + o.emit_slurm + "'");
  file << s.str();
  file.close();
  if (!file) throw std::runtime_error("error writing '" + o.emit_slurm + "'");
  fs::permissions(o.emit_slurm, fs::perms::owner_exec | fs::perms::group_exec, fs::perm_options::add);
}

// Splits a CSV line into fields (quoted fields as put_text writes them); false if a quote is
// left open.
bool first_field(const std::string& line, std::string& field) {
  field.clear();
  if (!line.empty() && line[0] == '"') return false;  // the index is a number, never quoted
  field = line.substr(0, line.find(','));
  return true;
}

}  // namespace

SweepPlan make_sweep_plan(const SweepOptions& options) {
  std::optional<control::Preset> preset = control::find_preset(options.preset);
  if (!preset) throw CliError("unknown preset '" + options.preset + "'");
  if (options.seed) preset->plant.tracker.seed = *options.seed;
  if (options.anti_windup) preset->anti_windup = *options.anti_windup;
  if (options.shaping) preset->shaping = *options.shaping;
  SweepPlan plan;
  plan.settings.preset = *preset;
  plan.settings.duration_s = options.duration_s > 0.0 ? options.duration_s : kDefaultSweepDuration_s;
  plan.settings.mapping = options.mapping;
  if (options.force) {
    ForceEvent force;
    force.t0_s = options.force->t0_s;
    force.force_n = options.force->force_n;
    if (options.force->duration_s) force.duration_s = *options.force->duration_s;
    plan.settings.force = force;
  }
  plan.grid = options.grid;
  if (!options.targets.empty()) {
    plan.targets = read_targets_csv(options.targets);
  } else {
    // Row-major over the axes as given: the last one varies fastest.
    std::vector<std::size_t> at(plan.grid.size(), 0);
    for (;;) {
      std::vector<double> cell;
      for (std::size_t a = 0; a < plan.grid.size(); ++a) cell.push_back(plan.grid[a].values_rad[at[a]]);
      plan.targets.push_back(grid_tip(*preset, plan.grid, cell));
      plan.cells.push_back(std::move(cell));
      std::size_t a = plan.grid.size();
      while (a > 0 && ++at[a - 1] == plan.grid[a - 1].values_rad.size()) at[--a] = 0;
      if (a == 0) break;
    }
  }
  plan.gains = gain_sets(*preset, options);
  for (std::size_t t = 0; t < plan.targets.size(); ++t) {
    for (const SweepEstimator& e : options.estimators) {
      for (std::size_t g = 0; g < plan.gains.size(); ++g) {
        SweepRun run;
        run.index = plan.runs.size();
        run.target_index = static_cast<int>(t);
        run.target_m = plan.targets[t];
        run.estimator_label = e.label;
        run.estimator = e.kind;
        if (e.rbfnn_set) run.rbfnn = *e.rbfnn_set == "paper" ? preset->rbfnn_paper : preset->rbfnn_default;
        run.gains_index = static_cast<int>(g);
        if (!options.gains.empty()) run.gains = plan.gains[g];
        plan.runs.push_back(std::move(run));
      }
    }
  }
  return plan;
}

std::vector<SweepRun> shard_runs(const std::vector<SweepRun>& runs, int index, int count) {
  std::vector<SweepRun> out;
  for (const SweepRun& run : runs)
    if (run.index % static_cast<std::size_t>(count) == static_cast<std::size_t>(index)) out.push_back(run);
  return out;
}

std::string sweep_csv_header(const SweepPlan& plan) {
  std::string h = "index,target_index,x_m,y_m,z_m";
  for (const GridAxis& a : plan.grid) h += "," + a.name + "_rad";
  h += ",estimator,gains_index,kp,km,kv,alpha,ki,reached_1mm,settle_1mm_s,overshoot_pct,step_m,final_error_m,iae_m_s,"
       "effort_u2_s,failure,failure_detail\n";
  return h;
}

std::string sweep_csv_row(const SweepPlan& plan, const SweepRun& run, const SweepResult& r) {
  std::string s;
  const auto comma = [&] { s += ','; };
  s += std::to_string(run.index);
  comma();
  s += std::to_string(run.target_index);
  for (int k = 0; k < 3; ++k) {
    comma();
    put_number(s, run.target_m[k]);
  }
  if (!plan.grid.empty()) {
    for (double v : plan.cells[static_cast<std::size_t>(run.target_index)]) {
      comma();
      put_number(s, v);
    }
  }
  comma();
  put_text(s, run.estimator_label);
  const auto g = static_cast<std::size_t>(std::max(0, run.gains_index));
  const control::Gains& gains = plan.gains[g];
  s += "," + std::to_string(g);
  for (double v : {gains.kp, gains.km, gains.kv, gains.alpha, gains.ki}) {
    comma();
    put_number(s, v);
  }
  s += r.reached ? ",1" : ",0";
  for (double v : {r.settle_s, r.overshoot_pct, r.step_m, r.final_error_m, r.iae_m_s, r.effort_u2_s}) {
    comma();
    put_number(s, v);
  }
  comma();
  s += to_string(r.failure);
  comma();
  put_text(s, r.detail);
  s += '\n';
  return s;
}

Json sweep_summary(const SweepPlan& plan, const std::vector<SweepRun>& runs, const std::vector<SweepResult>& results) {
  struct Group {
    std::string estimator;
    std::size_t gains = 0;
    std::size_t runs = 0;
    std::size_t reached = 0;
    std::vector<double> settle, overshoot, final_error;
    std::map<std::string, std::size_t> failures;
  };
  std::vector<Group> groups;
  for (std::size_t i = 0; i < runs.size(); ++i) {
    const auto g = static_cast<std::size_t>(std::max(0, runs[i].gains_index));
    auto it = std::find_if(groups.begin(), groups.end(),
                           [&](const Group& x) { return x.estimator == runs[i].estimator_label && x.gains == g; });
    if (it == groups.end()) {
      Group group;
      group.estimator = runs[i].estimator_label;
      group.gains = g;
      groups.push_back(std::move(group));
      for (SweepFailure f : {SweepFailure::kNeverWithinBand, SweepFailure::kUnreachable, SweepFailure::kFault})
        groups.back().failures[to_string(f)] = 0;
      it = groups.end() - 1;
    }
    const SweepResult& r = results[i];
    ++it->runs;
    if (r.reached) {
      ++it->reached;
      it->settle.push_back(r.settle_s);
    }
    if (std::isfinite(r.overshoot_pct)) it->overshoot.push_back(r.overshoot_pct);
    if (std::isfinite(r.final_error_m)) it->final_error.push_back(r.final_error_m);
    if (r.failure != SweepFailure::kNone) ++it->failures[to_string(r.failure)];
  }
  Json out = Json::array();
  for (const Group& g : groups) {
    Json failures = Json::object();
    for (SweepFailure f : {SweepFailure::kNeverWithinBand, SweepFailure::kUnreachable, SweepFailure::kFault})
      failures[to_string(f)] = g.failures.at(to_string(f));
    Json item{{"estimator", g.estimator},
              {"gains_index", g.gains},
              {"gains", gains_to_json(plan.gains[g.gains])},
              {"runs", g.runs},
              {"reached", g.reached},
              {"settle_1mm_s",
               {{"median", number_or_null(quantile(g.settle, 0.5))}, {"p90", number_or_null(quantile(g.settle, 0.9))}}},
              {"overshoot_pct", {{"median", number_or_null(quantile(g.overshoot, 0.5))}}},
              {"final_error_m", {{"median", number_or_null(quantile(g.final_error, 0.5))}}},
              {"failures", failures}};
    out.push_back(std::move(item));
  }
  return out;
}

int run_sweep_command(const SweepOptions& options) {
  const SweepPlan plan = make_sweep_plan(options);
  if (!options.emit_slurm.empty()) {
    write_slurm(options, plan.runs.size());
    if (!options.quiet)
      std::cerr << "sweep: wrote " << options.emit_slurm << " (" << plan.runs.size() << " runs in " << options.shards
                << " shards); submit it with: bash " << options.emit_slurm << "\n";
    std::cout << Json{{"slurm_script", options.emit_slurm},
                      {"runs_total", plan.runs.size()},
                      {"shards", options.shards}}
                     .dump()
              << std::endl;
    return 0;
  }
  const std::vector<SweepRun> runs = shard_runs(plan.runs, options.shard_index, options.shard_count);

  // Output paths fail before the runs, not after them. The CSV appears under its name only when
  // complete (a killed shard leaves no file that sweep-merge could take for a whole one).
  const std::string partial = options.out + ".partial";
  std::ofstream csv;
  if (!options.out.empty()) {
    csv.open(partial, std::ios::binary | std::ios::trunc);
    if (!csv) throw CliError("cannot write '" + options.out + "'");
  }
  if (!options.plot.empty()) {
    std::error_code ec;
    fs::create_directories(options.plot, ec);
    if (!fs::is_directory(options.plot)) throw CliError("--plot: cannot create directory '" + options.plot + "'");
  }

  const int jobs = sweep_jobs(options.jobs);
  const auto wall_start = std::chrono::steady_clock::now();
  SweepProgressBar bar(std::cerr, isatty(STDERR_FILENO) == 1, "sweep " + plan.settings.preset.name);
  SweepProgress progress;
  if (!options.quiet) progress = [&](std::size_t done, std::size_t total) { bar.update(done, total); };
  const std::vector<SweepResult> results = run_sweep(plan.settings, runs, jobs, progress);
  const double wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - wall_start).count();

  if (csv.is_open()) {
    std::string text = sweep_csv_header(plan);
    for (std::size_t i = 0; i < runs.size(); ++i) text += sweep_csv_row(plan, runs[i], results[i]);
    csv << text;
    csv.close();
    if (!csv) throw std::runtime_error("error writing '" + partial + "'");
    fs::rename(partial, options.out);
  }
  double run_wall_s = 0.0;
  for (const SweepResult& r : results) run_wall_s += r.wall_s;
  Json summary{{"preset", plan.settings.preset.name},
               {"runs", runs.size()},
               {"runs_total", plan.runs.size()},
               {"shard", shard_text(options)},
               {"jobs", jobs},
               {"duration_s", plan.settings.duration_s},
               {"anti_windup", plan.settings.preset.anti_windup},
               {"shaping", plan.settings.preset.shaping},
               {"wall_time_s", wall_s},
               {"runs_per_s", number_or_null(static_cast<double>(runs.size()) / wall_s)},
               {"mean_run_wall_s", number_or_null(runs.empty() ? NAN : run_wall_s / static_cast<double>(runs.size()))},
               {"estimators", sweep_summary(plan, runs, results)}};
  if (!options.plot.empty()) {
    write_heatmaps(plan, runs, results, options.estimators, options.plot);
    std::ofstream file(fs::path(options.plot) / "summary.json", std::ios::binary | std::ios::trunc);
    file << summary.dump(2) << '\n';
    if (!file) throw std::runtime_error("cannot write " + (fs::path(options.plot) / "summary.json").string());
  }
  hardware::report_mujoco_warnings(stderr);  // the runs' MuJoCo warnings, recorded by the hook
  std::cout << summary.dump() << std::endl;
  return 0;
}

int run_sweep_merge(const SweepMergeOptions& options) {
  std::string header;
  std::map<std::size_t, std::string> rows;  // by run index
  std::map<std::size_t, std::string> where;
  for (const std::string& name : options.inputs) {
    std::ifstream in(name, std::ios::binary);
    if (!in) throw CliError("sweep-merge: cannot read '" + name + "'");
    std::string line;
    if (!std::getline(in, line)) throw CliError("sweep-merge: " + name + " is empty (no header)");
    if (header.empty())
      header = line;
    else if (line != header)
      throw CliError("sweep-merge: the header of " + name + " differs from that of " + options.inputs[0] +
                     " (shards of different sweeps?)");
    int number = 1;
    while (std::getline(in, line)) {
      ++number;
      if (line.empty()) continue;
      std::string field;
      std::size_t index = 0;
      const bool ok = first_field(line, field);
      const auto r = std::from_chars(field.data(), field.data() + field.size(), index);
      if (!ok || field.empty() || r.ec != std::errc{} || r.ptr != field.data() + field.size())
        throw CliError("sweep-merge: " + name + " line " + std::to_string(number) +
                       ": no run index in the first column");
      const std::string at = name + " line " + std::to_string(number);
      if (!rows.emplace(index, line).second)
        throw CliError("sweep-merge: run " + std::to_string(index) + " is in " + where[index] + " and in " + at);
      where[index] = at;
    }
  }
  if (rows.empty()) throw CliError("sweep-merge: the inputs hold no rows");
  const std::size_t expected = options.runs.value_or(rows.rbegin()->first + 1);
  std::vector<std::size_t> missing;
  for (std::size_t i = 0; i < expected; ++i)
    if (!rows.count(i)) missing.push_back(i);
  if (!missing.empty()) {
    std::string list;
    for (std::size_t k = 0; k < missing.size() && k < 10; ++k) list += (k ? ", " : "") + std::to_string(missing[k]);
    if (missing.size() > 10) list += ", ...";
    throw CliError("sweep-merge: " + std::to_string(missing.size()) + " of " + std::to_string(expected) +
                   " runs missing (index " + list + "); is a shard's file missing or incomplete?");
  }
  if (rows.rbegin()->first >= expected)
    throw CliError("sweep-merge: run " + std::to_string(rows.rbegin()->first) + " (" + where[rows.rbegin()->first] +
                   ") is beyond --runs " + std::to_string(expected));
  std::string text = header + "\n";
  for (const auto& [index, line] : rows) text += line + "\n";
  std::ofstream out(options.out, std::ios::binary | std::ios::trunc);
  if (!out) throw CliError("sweep-merge: cannot write '" + options.out + "'");
  out << text;
  out.close();
  if (!out) throw std::runtime_error("error writing '" + options.out + "'");
  std::cout << Json{{"out", options.out}, {"runs", rows.size()}, {"inputs", options.inputs.size()}}.dump() << std::endl;
  return 0;
}

}  // namespace softarm::server
