#include "server/tune.hpp"

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <mutex>
#include <random>
#include <sstream>
#include <stdexcept>
#include <thread>

#include "control/kinematics.hpp"
#include "control/metrics.hpp"
#include "control/presets.hpp"
#include "hardware/sim_plant.hpp"
#include "server/cli.hpp"
#include "server/plan.hpp"
#include "server/plot.hpp"
#include "server/simulation.hpp"

namespace softarm::server {
namespace {

using control::Gains;
using control::Vec3;

constexpr int kDims = 5;                  // kp, km, kv, alpha, kI
using Point = std::array<double, kDims>;  // log(g / g_preset) per gain
constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kMinStepLog = 0.01;  // the coordinate search stops below a 1 % step
constexpr int kCoordinateCandidates = 2 * kDims;

Gains gains_at(const Gains& base, const Point& x) {
  Gains g;
  g.kp = base.kp * std::exp(x[0]);
  g.km = base.km * std::exp(x[1]);
  g.kv = base.kv * std::exp(x[2]);
  g.alpha = base.alpha * std::exp(x[3]);
  g.ki = base.ki * std::exp(x[4]);
  return g;
}

// A uniform number in [0, 1) from the generator's bits: the same sequence on every standard
// library (std::uniform_real_distribution is not specified bit for bit).
double uniform(std::mt19937& rng) { return (static_cast<double>(rng()) + 0.5) / 4294967296.0; }

double run_duration_s(const TuneSettings& settings) {
  return settings.plan ? static_cast<double>(settings.plan->ticks) * settings.sweep.preset.control_period_s
                       : settings.sweep.duration_s;
}

std::size_t scenario_runs(const TuneSettings& settings) { return settings.plan ? 1 : settings.targets.size(); }

// The cost of one run (TuneWeights), reference_effort the preset gains' on the same run.
double run_cost(const TuneSettings& settings, const SweepResult& r, double reference_effort) {
  if (r.failure == SweepFailure::kFault || r.failure == SweepFailure::kUnreachable) return kInf;
  const TuneWeights& w = settings.weights;
  const double settle = r.reached ? r.settle_s : run_duration_s(settings) + w.miss_penalty_s;
  const double overshoot = std::isfinite(r.overshoot_pct) ? r.overshoot_pct : 0.0;
  const double effort = std::isfinite(reference_effort) && reference_effort > 0.0 && std::isfinite(r.effort_u2_s)
                            ? r.effort_u2_s / reference_effort
                            : 0.0;
  return settle + w.overshoot_s_per_pct * overshoot + w.effort_s * effort;
}

std::string format(double v, int precision = 4) {
  if (!std::isfinite(v)) return "-";
  std::ostringstream s;
  s << std::setprecision(precision) << v;
  return s.str();
}

std::string gains_text(const Gains& g) {
  return "kp=" + format(g.kp) + ",km=" + format(g.km) + ",kv=" + format(g.kv) + ",alpha=" + format(g.alpha) +
         ",ki=" + format(g.ki);
}

class Search {
 public:
  Search(const TuneSettings& settings, const std::function<void(const TuneProgress&)>& progress,
         const std::atomic<bool>* cancel)
      : settings_(settings),
        progress_(progress),
        cancel_(cancel),
        per_(scenario_runs(settings)),
        max_candidates_(static_cast<std::size_t>(settings.budget_runs) / std::max<std::size_t>(1, per_)),
        base_(settings.sweep.preset.gains),
        box_(std::log(settings.range)),
        start_(std::chrono::steady_clock::now()) {}

  TuneResult run() {
    result_.preset_gains = base_;
    result_.preset_report = tune_report(settings_.sweep.preset, base_);
    result_.best_gains = base_;
    const std::size_t coarse = max_candidates_ > 1 ? (4 * (max_candidates_ - 1) + 9) / 10 : 0;
    rounds_estimate_ = 1 + static_cast<int>((max_candidates_ - 1 - coarse + kCoordinateCandidates - 1) /
                                            static_cast<std::size_t>(kCoordinateCandidates));

    // Round 0: the preset's gains (the reference of every cost), then the coarse sample.
    std::vector<Point> batch = {Point{}};
    for (const Point& p : latin_hypercube(coarse)) batch.push_back(p);
    if (!evaluate(batch, 0)) return finish();

    // Coordinate search from the best point.
    double step = box_ / 2.0;
    int round = 1;
    while (candidates_ < max_candidates_ && step >= kMinStepLog) {
      std::vector<Point> moves;
      for (int d = 0; d < kDims; ++d) {
        for (const double sign : {1.0, -1.0}) {
          Point x = best_;
          x[d] += sign * step;
          if (std::abs(x[d]) > box_ + 1e-12) continue;  // outside the box: not a candidate
          if (!certified(x) || seen(x)) continue;
          moves.push_back(x);
        }
      }
      moves.resize(std::min(moves.size(), max_candidates_ - candidates_));
      if (moves.empty()) {
        step /= 2.0;
        continue;
      }
      const double before = result_.best_cost;
      if (!evaluate(moves, round)) return finish();
      if (!(result_.best_cost < before)) step /= 2.0;
      ++round;
    }
    return finish();
  }

 private:
  bool certified(const Point& x) {
    if (tune_report(settings_.sweep.preset, gains_at(base_, x)).ok) return true;
    ++result_.rejected;
    return false;
  }

  bool seen(const Point& x) const {
    return std::any_of(points_.begin(), points_.end(), [&](const Point& p) {
      for (int d = 0; d < kDims; ++d)
        if (std::abs(p[d] - x[d]) > 1e-9) return false;
      return true;
    });
  }

  // n points, one per stratum along every gain; a point the report refuses is drawn again in its
  // strata (then anywhere in the box) until one passes.
  std::vector<Point> latin_hypercube(std::size_t n) {
    std::vector<Point> out;
    if (n == 0) return out;
    std::mt19937 rng(settings_.seed);
    std::array<std::vector<std::size_t>, kDims> strata;
    for (auto& s : strata) {
      s.resize(n);
      for (std::size_t i = 0; i < n; ++i) s[i] = i;
      for (std::size_t i = n - 1; i > 0; --i) std::swap(s[i], s[static_cast<std::size_t>(rng() % (i + 1))]);
    }
    const double width = 2.0 * box_ / static_cast<double>(n);
    for (std::size_t i = 0; i < n; ++i) {
      for (int attempt = 0; attempt < 200; ++attempt) {
        Point x;
        for (int d = 0; d < kDims; ++d) {
          const double cell = attempt < 20 ? static_cast<double>(strata[d][i]) : uniform(rng) * static_cast<double>(n);
          x[d] = -box_ + width * (std::floor(cell) + uniform(rng));
        }
        if (certified(x)) {
          out.push_back(x);
          break;
        }
      }
    }
    return out;
  }

  // Runs the points (each over the scenario) on the sweep engine; false once cancelled.
  bool evaluate(const std::vector<Point>& points, int round) {
    std::vector<SweepRun> runs;
    for (std::size_t c = 0; c < points.size(); ++c) {
      for (std::size_t t = 0; t < per_; ++t) {
        SweepRun run;
        run.index = runs.size();
        run.target_index = static_cast<int>(t);
        if (!settings_.plan) run.target_m = settings_.targets[t];
        run.plan = settings_.plan;
        run.estimator = settings_.estimator;
        run.estimator_label = settings_.estimator_label;
        run.gains_index = static_cast<int>(candidates_ + c);
        run.gains = gains_at(base_, points[c]);
        runs.push_back(std::move(run));
      }
    }
    const std::size_t runs_before = result_.runs;
    round_ = round;
    report(runs_before);
    const std::vector<SweepResult> rows = run_sweep(
        settings_.sweep, runs, settings_.jobs, [&](std::size_t done, std::size_t) { report(runs_before + done); },
        cancel_);
    const bool cancelled = cancel_ != nullptr && cancel_->load();
    for (std::size_t c = 0; c < points.size(); ++c) {
      const auto first = rows.begin() + static_cast<std::ptrdiff_t>(c * per_);
      std::vector<SweepResult> mine(first, first + static_cast<std::ptrdiff_t>(per_));
      if (std::any_of(mine.begin(), mine.end(), [](const SweepResult& r) { return r.detail == "cancelled"; })) {
        if (candidates_ == 0) break;  // without the preset's runs no cost has its reference
        continue;
      }
      result_.runs += per_;
      if (candidates_ == 0) reference_effort_ = mine;  // the preset's
      TuneCandidate candidate;
      candidate.gains = gains_at(base_, points[c]);
      candidate.certified = tune_report(settings_.sweep.preset, candidate.gains).ok;
      candidate.round = round;
      std::vector<double> costs;
      double sum = 0.0;
      for (std::size_t t = 0; t < per_; ++t) {
        costs.push_back(run_cost(settings_, mine[t], reference_effort_[t].effort_u2_s));
        sum += costs.back();
      }
      candidate.cost = sum / static_cast<double>(per_);
      if (candidates_ == 0) {
        result_.preset_cost = candidate.cost;
        result_.before = mine;
        result_.before_costs = costs;
      }
      // The preset's gains compete only if certified; a fault (infinite cost) never wins.
      if (candidate.certified && candidate.cost < result_.best_cost) {
        result_.best_cost = candidate.cost;
        result_.best_gains = candidate.gains;
        result_.after = mine;
        result_.after_costs = costs;
        best_ = points[c];
      }
      result_.evaluated.push_back(candidate);
      points_.push_back(points[c]);
      ++candidates_;
    }
    result_.rounds = round + 1;
    report(result_.runs);
    if (cancelled) result_.cancelled = true;
    return !cancelled;
  }

  void report(std::size_t runs_done) {
    if (!progress_) return;
    TuneProgress p;
    p.round = round_;
    p.rounds = std::max(rounds_estimate_, round_ + 1);
    p.runs_done = runs_done;
    p.runs_total = max_candidates_ * per_;
    p.best_cost = result_.best_cost;
    p.elapsed_s = elapsed_s();
    progress_(p);
  }

  double elapsed_s() const { return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count(); }

  TuneResult finish() {
    result_.best_report = tune_report(settings_.sweep.preset, result_.best_gains);
    if (result_.after.empty()) {  // nothing certified ran: the preset's rows stand for both
      result_.after = result_.before;
      result_.after_costs = result_.before_costs;
    }
    result_.wall_s = elapsed_s();
    return std::move(result_);
  }

  const TuneSettings& settings_;
  const std::function<void(const TuneProgress&)>& progress_;
  const std::atomic<bool>* cancel_;
  const std::size_t per_;
  const std::size_t max_candidates_;
  const Gains base_;
  const double box_;
  const std::chrono::steady_clock::time_point start_;
  TuneResult result_;
  std::vector<SweepResult> reference_effort_;
  std::vector<Point> points_;  // evaluated
  Point best_{};
  std::size_t candidates_ = 0;
  int round_ = 0;
  int rounds_estimate_ = 1;
};

Json run_json(const SweepResult& r, double cost) {
  Json j = Json::object();
  j["reached"] = r.reached;
  j["settle_s"] = number_or_null(r.settle_s);
  j["overshoot_pct"] = number_or_null(r.overshoot_pct);
  j["final_error_m"] = number_or_null(r.final_error_m);
  j["effort_u2_s"] = number_or_null(r.effort_u2_s);
  j["cost"] = number_or_null(cost);
  j["failure"] = to_string(r.failure);
  return j;
}

}  // namespace

std::vector<Vec3> default_tune_targets(const control::Preset& preset) {
  const control::ChainModel chain = control::chain_model(preset);
  auto tip = [&](double theta1, double phi1, double theta2) {
    control::JointVars q;
    q.theta_rad[0] = theta1;
    q.phi_rad[0] = phi1;
    q.theta_rad[1] = theta2;
    q.phi_rad[1] = preset.fixed_phi_rad[1];
    return control::tip_position(chain, q);
  };
  if (preset.planar) return {tip(0.5, 0.0, 0.0), tip(1.0, 0.0, 0.0)};
  if (preset.fmas == 1) return {tip(0.6, -0.4, 0.0), tip(0.6, 0.4, 0.0), tip(1.0, 0.0, 0.0)};
  return {tip(0.5, 0.5, 0.5), tip(0.8, 0.5, 0.2)};
}

double default_tune_duration_s(const control::Preset& preset) {
  if (preset.planar) return 30.0;
  return preset.fmas == 1 ? 12.0 : 20.0;
}

control::StabilityReport tune_report(const control::Preset& preset, const Gains& gains) {
  return control::stability_report(gains, preset.model, preset.sigma_min, preset.sigma_dot_max);
}

TuneResult run_tune(const TuneSettings& settings, const std::function<void(const TuneProgress&)>& progress,
                    const std::atomic<bool>* cancel) {
  const std::size_t per = scenario_runs(settings);
  if (per == 0) throw std::invalid_argument("a tune needs a plan or at least one target");
  if (settings.budget_runs < 0 || static_cast<std::size_t>(settings.budget_runs) < per)
    throw std::invalid_argument("the budget (" + std::to_string(settings.budget_runs) +
                                " runs) must cover the scenario once (" + std::to_string(per) + " runs)");
  if (!(settings.range > 1.0) || !std::isfinite(settings.range))
    throw std::invalid_argument("the search range must be a finite factor > 1");
  Search search(settings, progress, cancel);
  return search.run();
}

Json tune_result_to_json(const TuneSettings& settings, const TuneResult& result) {
  const control::Preset& preset = settings.sweep.preset;
  Json j = Json::object();
  j["preset"] = preset.name;
  j["estimator"] = settings.estimator_label;
  j["scenario"] = settings.plan ? "plan" : "targets";
  j["duration_s"] = number_or_null(run_duration_s(settings));
  j["budget_runs"] = settings.budget_runs;
  j["seed"] = settings.seed;
  j["runs"] = result.runs;
  j["rounds"] = result.rounds;
  j["candidates"] = result.evaluated.size();
  j["rejected"] = result.rejected;
  j["cancelled"] = result.cancelled;
  j["wall_s"] = result.wall_s;
  j["weights"] = {{"miss_penalty_s", settings.weights.miss_penalty_s},
                  {"overshoot_s_per_pct", settings.weights.overshoot_s_per_pct},
                  {"effort_s", settings.weights.effort_s}};
  j["preset_gains"] = gains_to_json(result.preset_gains);
  j["gains"] = gains_to_json(result.best_gains);
  j["preset_cost"] = number_or_null(result.preset_cost);
  j["cost"] = number_or_null(result.best_cost);
  j["stability"] = check_gains_to_json(preset, result.best_gains, result.best_report);
  Json rows = Json::array();
  for (std::size_t i = 0; i < result.before.size(); ++i) {
    Json row = Json::object();
    if (settings.plan)
      row["plan"] = true;
    else
      row["target_m"] = {settings.targets[i].x(), settings.targets[i].y(), settings.targets[i].z()};
    row["before"] = run_json(result.before[i], result.before_costs[i]);
    if (i < result.after.size()) row["after"] = run_json(result.after[i], result.after_costs[i]);
    rows.push_back(std::move(row));
  }
  j["before_after"] = std::move(rows);
  return j;
}

std::string tune_result_table(const TuneSettings& settings, const TuneResult& result) {
  std::ostringstream s;
  s << "tune " << settings.sweep.preset.name << " " << settings.estimator_label << ": " << result.runs << " runs, "
    << result.evaluated.size() << " gain sets in " << result.rounds << " rounds, " << result.rejected
    << " points refused by (23a)/(23b), " << format(result.wall_s, 3) << " s"
    << (result.cancelled ? " (cancelled)" : "") << "\n";
  s << "  preset gains " << gains_text(result.preset_gains) << "  cost " << format(result.preset_cost) << " s\n";
  s << "  tuned gains  " << gains_text(result.best_gains) << "  cost " << format(result.best_cost) << " s\n";
  s << std::left << std::setw(28) << "target (mm)" << std::setw(8) << "gains" << std::right << std::setw(10)
    << "settle s" << std::setw(13) << "overshoot %" << std::setw(10) << "final mm" << std::setw(12) << "effort"
    << std::setw(9) << "cost"
    << "\n";
  for (std::size_t i = 0; i < result.before.size(); ++i) {
    std::string where = "plan";
    if (!settings.plan) {
      const Vec3& t = settings.targets[i];
      where = "(" + format(t.x() * 1e3, 3) + ", " + format(t.y() * 1e3, 3) + ", " + format(t.z() * 1e3, 3) + ")";
    }
    for (int k = 0; k < 2; ++k) {
      const bool after = k == 1;
      if (after && i >= result.after.size()) break;
      const SweepResult& r = after ? result.after[i] : result.before[i];
      const double cost = after ? result.after_costs[i] : result.before_costs[i];
      s << std::left << std::setw(28) << (after ? "" : where) << std::setw(8) << (after ? "tuned" : "preset")
        << std::right << std::setw(10) << (r.reached ? format(r.settle_s, 3) : std::string("miss")) << std::setw(13)
        << format(r.overshoot_pct, 3) << std::setw(10) << format(r.final_error_m * 1e3, 3) << std::setw(12)
        << format(r.effort_u2_s, 4) << std::setw(9) << format(cost, 4) << "\n";
    }
  }
  return s.str();
}

std::vector<std::uint8_t> tune_figure_png(const TuneSettings& settings, const TuneResult& result) {
  const control::Preset& preset = settings.sweep.preset;
  const std::size_t per = scenario_runs(settings);
  const double duration_s = run_duration_s(settings);
  const std::vector<PlotSignal> signals = {PlotSignal::kTip};
  std::array<PlotAccumulator, 2> data = {
      PlotAccumulator(0.0, duration_s * static_cast<double>(per), kDefaultPlotWidth_px, signals),
      PlotAccumulator(0.0, duration_s * static_cast<double>(per), kDefaultPlotWidth_px, signals)};
  const std::array<Gains, 2> gains = {result.preset_gains, result.best_gains};
  // One thread per gains set, each running the scenario's runs in order into its own figure data.
  auto draw = [&](int which) {
    for (std::size_t t = 0; t < per; ++t) {
      const double offset_s = duration_s * static_cast<double>(t);
      SweepRun run;
      if (!settings.plan) run.target_m = settings.targets[t];
      run.plan = settings.plan;
      run.estimator = settings.estimator;
      run.gains = gains[static_cast<std::size_t>(which)];
      PlotAccumulator& acc = data[static_cast<std::size_t>(which)];
      run.on_sample = [&acc, offset_s](const control::Sample& sample) {
        control::Sample s = sample;
        s.t_s += offset_s;
        if (s.has_true_tip) s.tip_m = s.true_tip_m;  // the true tip, as the cost scores it
        s.has_true_tip = false;
        acc.add(s);
      };
      run_sweep_case(settings.sweep, run);
    }
  };
  std::thread other(draw, 1);
  draw(0);
  other.join();
  std::array<PlotTrial, 2> trials;
  for (std::size_t k = 0; k < 2; ++k) {
    FigureInfo info = run_trial_info(k == 0 ? "preset gains" : "tuned gains", preset, settings.estimator);
    info.estimator = settings.estimator_label;
    for (std::size_t t = 1; t < per; ++t)
      info.events.push_back({duration_s * static_cast<double>(t), "target " + std::to_string(t + 1)});
    trials[k] = PlotTrial{&data[k], info};
  }
  PlotOptions options;
  options.signals = signals;
  return render_comparison(trials, "tune " + preset.name + " " + settings.estimator_label + ": true tip vs target",
                           options)
      .png;
}

int run_tune_command(const TuneOptions& options) {
  std::optional<ParsedPlan> parsed;
  if (!options.plan.empty()) parsed = read_plan(options.plan);
  const std::string preset_name = !options.preset.empty() ? options.preset
                                  : parsed                ? parsed->plan.preset
                                                          : std::string();
  if (preset_name.empty()) throw CliError("tune needs --preset P (or a --plan, which names its preset)");
  const std::optional<control::Preset> preset = control::find_preset(preset_name);
  if (!preset) throw CliError("unknown preset '" + preset_name + "'");

  TuneSettings settings;
  settings.sweep.preset = *preset;
  settings.estimator = options.estimator;
  settings.budget_runs = options.budget;
  settings.seed = options.seed;
  settings.weights = options.weights;
  settings.jobs = options.jobs;
  if (parsed) {
    CompiledPlan compiled = compile_plan_file(
        options.plan, parsed->plan, std::move(parsed->problems), *preset,
        options.estimator_given ? std::optional<control::EstimatorKind>(options.estimator) : std::nullopt,
        settings.estimator);
    settings.plan = std::make_shared<const CompiledPlan>(std::move(compiled));
  } else {
    std::vector<Vec3> targets =
        options.targets.empty() ? default_tune_targets(*preset) : read_targets_csv(options.targets);
    for (Vec3& t : targets)
      t = checked_target(*preset, {t.x(), t.y(), t.z()}).target_m;  // throws for an unreachable one
    settings.targets = std::move(targets);
    settings.sweep.duration_s = options.duration_s > 0.0 ? options.duration_s : default_tune_duration_s(*preset);
  }
  settings.estimator_label = control::to_string(settings.estimator);
  if (static_cast<std::size_t>(settings.budget_runs) < scenario_runs(settings))
    throw CliError("--budget " + std::to_string(settings.budget_runs) + " is less than one pass of the scenario (" +
                   std::to_string(scenario_runs(settings)) + " runs)");

  auto last_bar = std::chrono::steady_clock::now() - std::chrono::seconds(1);
  const auto bar = [&](const TuneProgress& p) {
    const auto now = std::chrono::steady_clock::now();
    if (options.quiet || (now - last_bar < std::chrono::milliseconds(200) && p.runs_done < p.runs_total)) return;
    last_bar = now;
    const double rate = p.elapsed_s > 0.0 ? static_cast<double>(p.runs_done) / p.elapsed_s : 0.0;
    const double eta =
        rate > 0.0 ? static_cast<double>(p.runs_total - std::min(p.runs_total, p.runs_done)) / rate : kInf;
    std::cerr << "\rtune: round " << p.round + 1 << "/" << p.rounds << "  runs " << p.runs_done << "/" << p.runs_total
              << "  best cost " << format(p.best_cost) << " s  ETA "
              << (std::isfinite(eta) ? format(eta, 3) + " s" : "?") << "      " << std::flush;
  };
  const TuneResult result = run_tune(settings, bar);
  if (!options.quiet) std::cerr << "\n";

  hardware::report_mujoco_warnings(stderr);  // the runs' MuJoCo warnings, recorded by the hook
  std::cout << tune_result_table(settings, result);
  std::cout << "stability report of the tuned gains (softarm check-gains):\n"
            << check_gains_to_json(*preset, result.best_gains, result.best_report).dump() << "\n";
  if (!options.out.empty()) {
    const std::filesystem::path dir(options.out);
    std::filesystem::create_directories(dir);
    {
      std::ofstream json(dir / "tune.json", std::ios::binary);
      json << tune_result_to_json(settings, result).dump(2) << "\n";
      if (!json) throw std::runtime_error("cannot write " + (dir / "tune.json").string());
    }
    const std::vector<std::uint8_t> png = tune_figure_png(settings, result);
    std::ofstream file(dir / "tune.png", std::ios::binary);
    file.write(reinterpret_cast<const char*>(png.data()), static_cast<std::streamsize>(png.size()));
    if (!file) throw std::runtime_error("cannot write " + (dir / "tune.png").string());
    std::cout << "wrote " << (dir / "tune.json").string() << " and " << (dir / "tune.png").string() << "\n";
  }
  if (!std::isfinite(result.best_cost)) {
    std::cerr << "softarm: tune: no certified gains ran without a fault\n";
    return 1;
  }
  return 0;
}

}  // namespace softarm::server
