#include "server/simulation.hpp"

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <sstream>
#include <stdexcept>

#include "control/presets.hpp"
#include "db/database.hpp"
#include "db/sample_columns.hpp"
#include "hardware/sim_plant.hpp"
#include "server/api.hpp"
#include "server/cli.hpp"
#include "server/export_command.hpp"
#include "server/json_out.hpp"
#include "server/mcap_export.hpp"
#include "server/plan.hpp"
#include "server/plot.hpp"
#include "server/requests.hpp"

namespace softarm::server {
namespace {

using control::Vec3;

std::string format_point(const Vec3& p) {
  std::ostringstream s;
  s.precision(6);
  s << "(" << p.x() << ", " << p.y() << ", " << p.z() << ") m";
  return s.str();
}

}  // namespace

CheckedTarget checked_target(const control::Preset& preset, const std::vector<double>& target) {
  if (target.size() != 1 && target.size() != 3) throw std::invalid_argument("target: give x or x,y,z (metres)");
  for (double v : target)
    if (!std::isfinite(v)) throw std::invalid_argument("target: coordinates must be finite numbers");
  Vec3 wanted = control::rest_tip(preset);
  if (target.size() == 1)
    wanted.x() = target[0];
  else
    wanted = Vec3(target[0], target[1], target[2]);
  const control::Reach reach = control::reach(preset, wanted);
  if (!reach.reachable && !(reach.distance_m <= control::kTargetTolerance_m)) {
    throw UnreachableTarget("target " + format_point(wanted) + " is outside the reachable workspace of " + preset.name +
                                "; nearest reachable point " + format_point(reach.nearest_m),
                            reach.nearest_m);
  }
  // Unregulated coordinates follow the model (e.g. y for fma-1); a target just outside (within
  // the tolerance) is regulated to the nearest reachable point instead.
  CheckedTarget checked{reach.nearest_m, reach.joints};
  checked.requested_m = wanted;
  checked.adjusted = !reach.reachable;
  checked.adjusted_m = checked.adjusted ? reach.distance_m : 0.0;
  if (checked.adjusted) return checked;
  for (int c = 0; c < preset.channel_count; ++c) {
    const int k = preset.channels[c].coordinate;
    checked.target_m[k] = wanted[k];
  }
  return checked;
}

control::Path checked_path(const control::Preset& preset, const control::Path& path) {
  const std::array<bool, 3> regulated = control::regulated_axes(preset);
  const auto model_value = [&](const Vec3& p) {
    const Vec3 nearest = control::reach(preset, p).nearest_m;
    Vec3 out = p;
    for (int k = 0; k < 3; ++k)
      if (!regulated[k]) out[k] = nearest[k];
    return out;
  };
  static constexpr const char* kAxis[] = {"x", "y", "z"};
  std::string regulated_names;
  for (int k = 0; k < 3; ++k)
    if (regulated[k]) regulated_names += (regulated_names.empty() ? "" : ", ") + std::string(kAxis[k]);
  control::Path out = path;
  if (path.kind() == control::PathKind::kWaypoints) {
    std::vector<control::Waypoint> points = path.points();
    for (control::Waypoint& w : points) w.position_m = model_value(w.position_m);
    out = control::Path::waypoints(std::move(points), path.interpolation());
  } else {
    const std::array<bool, 3> moving = path.moving_axes();
    for (int k = 0; k < 3; ++k) {
      if (moving[k] && !regulated[k])
        throw std::invalid_argument(std::string("the path moves ") + kAxis[k] + ", which " + preset.name +
                                    " does not regulate (regulated: " + regulated_names + ")");
    }
    out = path.with_center(model_value(path.center_m()));
  }
  const control::PathReach reach = control::reach_path(preset, out);
  if (!reach.reachable) {
    std::ostringstream t;
    t << reach.t_s;
    throw UnreachablePath("the path leaves the reachable workspace of " + preset.name + " at t = " + t.str() +
                              " s: " + format_point(reach.position_m) + "; nearest reachable point " +
                              format_point(reach.nearest_m),
                          reach.t_s, reach.position_m, reach.nearest_m);
  }
  return out;
}

SimulatedRun::~SimulatedRun() = default;

SimulatedRun::SimulatedRun(const RunSpec& spec)
    : spec_(spec), metrics_(control::regulated_axes(spec.preset)), period_s_(spec.preset.control_period_s) {
  if (!(spec.duration_s > 0.0) || !std::isfinite(spec.duration_s))
    throw std::invalid_argument("duration must be a positive number of seconds");
  auto plant = std::make_unique<hardware::SimPlant>(spec.preset.plant, hardware::Seconds(period_s_));
  plant_ = plant.get();
  safe_ = std::make_unique<hardware::SafePlant>(std::move(plant), hardware::default_safety(spec.preset));
  regulator_ = std::make_unique<control::Regulator>(spec.preset);
  if (spec.rbfnn) regulator_->set_rbfnn(*spec.rbfnn);
  if (spec.mapping) regulator_->set_mapping(*spec.mapping);
  const CheckedTarget target = checked_target(
      spec.preset, spec.target_m ? std::vector<double>{spec.target_m->x(), spec.target_m->y(), spec.target_m->z()}
                                 : std::vector<double>{0.0});
  target_m_ = spec.target_m ? target.target_m : control::rest_tip(spec.preset);
  if (spec.target_m && target.adjusted)
    adjusted_ = CheckedTargetNote{target.requested_m, target.target_m, target.adjusted_m};
  if (spec.path || !spec.plan_paths.empty()) tracking_ = std::make_unique<control::TrackingAccumulator>();
  if (spec.path) {
    own_path_ = checked_path(spec.preset, *spec.path);
    start_path(&*own_path_);
    target_m_ = own_path_->at(0.0);
  }
  ticks_ = static_cast<std::int64_t>(std::llround(spec.duration_s / period_s_));
  safe_->activate();
  // The first measurement from the plant itself, as ControlLoop::start takes it.
  plant_->read(hardware::Seconds(0.0), hardware::Seconds(period_s_), measurement_);
  regulator_->reset(measurement_);
  regulator_->set_estimator(spec.estimator);
  regulator_->set_target(target_m_, spec.target_m && path_ == nullptr ? &target.joints : nullptr);
  metrics_.start(0.0, measurement_.tip[spec.preset.fmas - 1].position_m, target_m_);
  applied_.reserve(spec.plan.size());
}

// As ControlLoop::apply starts a path: path time 0 and the tracking window's clock at the next
// step(), both summed per period as the loop sums them; nullptr ends the path. tracking_ exists
// whenever a path can start (constructor, set_path), so nothing allocates here.
void SimulatedRun::start_path(const control::Path* path) noexcept {
  path_ = path;
  path_t_s_ = 0.0;
  tracking_t_s_ = 0.0;
  if (tracking_) tracking_->stop();
  if (path != nullptr)
    tracking_->start(control::regulated_axes(spec_.preset), path->moving_axes(), period_s_, path->tracking_start_s(),
                     path->period_s());
}

// As ControlLoop applies a plan's commands (the same tick, before the update).
void SimulatedRun::apply_plan(double t_s) noexcept {
  const std::vector<LoopCommand>& plan = spec_.plan;
  while (plan_next_ < plan.size() && plan[plan_next_].at_tick <= seq_) {
    const LoopCommand& c = plan[plan_next_++];
    switch (c.kind) {
      case LoopCommand::Kind::kTarget:
        // As the loop: a path from its time 0 (tracking from its own start), or a point.
        start_path(c.path);
        if (c.path != nullptr) break;
        target_m_ = c.vec;
        regulator_->set_target(c.vec, c.has_joints ? &c.joints : nullptr);
        break;
      case LoopCommand::Kind::kEstimator: regulator_->set_estimator(c.estimator, c.rbfnn_set); break;
      case LoopCommand::Kind::kGains: regulator_->set_gains(c.gains); break;
      case LoopCommand::Kind::kForce:
        plant_->set_tip_force(c.vec);
        // The end in samples, as the loop counts it.
        plan_force_end_seq_ = c.duration_s > 0.0
                                  ? seq_ + std::max<std::int64_t>(1, std::llround(c.duration_s / period_s_))
                                  : std::numeric_limits<std::int64_t>::max();
        break;
      default: break;  // a plan makes no other commands
    }
    if (applied_.empty() || applied_.back().step != c.plan_step) applied_.push_back(AppliedStep{c.plan_step, t_s});
  }
  if (plan_force_end_seq_ >= 0 && seq_ >= plan_force_end_seq_) {
    plant_->set_tip_force(Vec3::Zero());
    plan_force_end_seq_ = -1;
  }
}

void SimulatedRun::set_target(const Vec3& target_m) {
  const CheckedTarget target = checked_target(spec_.preset, {target_m.x(), target_m.y(), target_m.z()});
  target_m_ = target.target_m;
  if (target.adjusted) adjusted_ = CheckedTargetNote{target.requested_m, target.target_m, target.adjusted_m};
  start_path(nullptr);  // a point target ends the path
  own_path_.reset();
  regulator_->set_target(target_m_, &target.joints);
}

void SimulatedRun::set_path(const control::Path& path) {
  control::Path checked = checked_path(spec_.preset, path);
  if (!tracking_) tracking_ = std::make_unique<control::TrackingAccumulator>();
  start_path(nullptr);  // nothing points at the old copy while it is replaced
  own_path_ = std::move(checked);
  start_path(&*own_path_);
}

control::RunMetrics SimulatedRun::metrics() const {
  control::RunMetrics out = metrics_.result();
  if (tracking_) out.tracking = tracking_->result();
  return out;
}

void SimulatedRun::step(control::Sample& out) noexcept {
  const double t_s = static_cast<double>(seq_) * period_s_;
  const hardware::Seconds now(t_s);
  const hardware::Seconds period(period_s_);
  if (!spec_.plan.empty()) apply_plan(t_s);
  if (spec_.force) {
    const bool on = t_s >= spec_.force->t0_s && t_s < spec_.force->t0_s + spec_.force->duration_s;
    if (on != force_on_) {
      plant_->set_tip_force(on ? spec_.force->force_n : Vec3::Zero());
      force_on_ = on;
    }
  }
  if (path_ != nullptr) {
    // Moving target: the model's joints are not recomputed per tick (not real-time), so the
    // Jacobian mapping gets no feed-forward from them.
    target_m_ = path_->at(path_t_s_);
    regulator_->set_target(target_m_);
  }
  safe_->read(now, period, measurement_);
  measurement_.period_s = period_s_;
  // As the loop: after a fault the safety layer latched, the command is the vent and the
  // regulator only observes (there is no reset in a headless run: it stays vented).
  if (safe_->state() == hardware::SafetyState::kFault) {
    command_ = control::Command{};
    command_.fmas = spec_.preset.fmas;
    regulator_->observe(measurement_);
  } else {
    regulator_->update(measurement_, command_);
  }
  safe_->write(now, period, command_);

  const control::Mode mode =
      safe_->state() == hardware::SafetyState::kFault ? control::Mode::kFault : control::Mode::kRunning;
  control::fill_sample(out, seq_, t_s, mode, *regulator_, measurement_, command_);
  metrics_.add(t_s, period_s_, out.tip_m, out.target_m, control::sample_effort(out));
  if (path_ != nullptr) {
    if (tracking_->running()) {
      tracking_->add(tracking_t_s_, out.tip_m, target_m_);
      tracking_t_s_ += period_s_;
    }
    path_t_s_ += period_s_;
  }
  ++seq_;
}

ParsedPlan read_plan(const std::string& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in) throw CliError("cannot read plan '" + file + "'");
  std::ostringstream text;
  text << in.rdbuf();
  const Parsed<Json> json = parse_json(text.str());
  if (!json)
    throw CliError("plan " + file + ": not valid JSON: " + json.error().body["error"]["message"].get<std::string>());
  ParsedPlan parsed = parse_plan(json.value());
  // Without a known preset there is nothing to check the steps against.
  if (!parsed.problems.empty() && !control::find_preset(parsed.plan.preset))
    throw CliError("plan " + file + ": " + std::to_string(parsed.problems.size()) + " problem(s):\n" +
                   plan_problems_text(parsed.problems));
  return parsed;
}

CompiledPlan compile_plan_file(const std::string& file, Plan& plan, std::vector<PlanProblem> shape_problems,
                               const control::Preset& preset, std::optional<control::EstimatorKind> override_kind,
                               control::EstimatorKind& estimator) {
  estimator = apply_estimator_override(plan, override_kind, estimator);
  CompiledPlan compiled = compile_plan(plan, PlanContext{&preset, preset.gains, estimator, true});
  const std::vector<PlanProblem> problems = merge_problems(std::move(shape_problems), compiled.problems);
  if (!problems.empty())
    throw CliError("plan " + file + ": " + std::to_string(problems.size()) + " problem(s):\n" +
                   plan_problems_text(problems));
  return compiled;
}

int run_simulate(const SimulateOptions& options) {
  std::optional<Plan> plan;
  std::vector<PlanProblem> plan_problems;
  if (!options.plan.empty()) {
    ParsedPlan parsed = read_plan(options.plan);
    plan = std::move(parsed.plan);
    plan_problems = std::move(parsed.problems);
  }
  const std::string preset_name = plan ? plan->preset : options.preset;
  std::optional<control::Preset> preset = control::find_preset(preset_name);
  if (!preset) throw CliError("unknown preset '" + preset_name + "'");
  if (options.seed) preset->plant.tracker.seed = *options.seed;
  if (options.anti_windup) preset->anti_windup = *options.anti_windup;
  if (options.shaping) preset->shaping = *options.shaping;
  preset->gains = apply_gains(preset->gains, options.gains);

  RunSpec spec;
  spec.preset = *preset;
  spec.estimator = options.estimator;
  spec.rbfnn = options.rbfnn == "paper" ? preset->rbfnn_paper : preset->rbfnn_default;
  spec.mapping = options.mapping;
  spec.duration_s = options.duration_s > 0.0 ? options.duration_s : kDefaultSimulateDuration_s;
  if (plan) {
    spec.estimator = control::EstimatorKind::kIntegral;
    CompiledPlan compiled = compile_plan_file(
        options.plan, *plan, std::move(plan_problems), *preset,
        options.estimator_given ? std::optional<control::EstimatorKind>(options.estimator) : std::nullopt,
        spec.estimator);
    spec.plan = std::move(compiled.schedule);
    spec.plan_paths = std::move(compiled.paths);
    spec.duration_s = plan->duration_s;
  }
  if (options.force) {
    ForceEvent force;
    force.t0_s = options.force->t0_s;
    force.force_n = options.force->force_n;
    if (options.force->duration_s) force.duration_s = *options.force->duration_s;
    spec.force = force;
  }
  if (options.target) {
    const CheckedTarget target = checked_target(*preset, *options.target);
    spec.target_m = target.target_m;
    if (target.adjusted)
      std::cerr << "simulate: note: target " << format_point(target.requested_m) << " is " << target.adjusted_m * 1e3
                << " mm outside the reachable workspace (within the " << control::kTargetTolerance_m * 1e3
                << " mm tolerance); regulating to the nearest reachable point " << format_point(target.target_m)
                << "\n";
  }
  if (options.path) {
    const PathSpec& p = *options.path;
    const Vec3 center = spec.target_m.value_or(control::rest_tip(*preset));
    try {
      switch (p.kind) {
        case control::PathKind::kSine:
          spec.path = control::Path::sine(p.axis, p.amplitude_m, p.period_s, 0.0, center);
          break;
        case control::PathKind::kCircle:
          spec.path = control::Path::circle(p.axis, p.axis_b, p.amplitude_m, p.period_s, 0.0, center);
          break;
        case control::PathKind::kWaypoints:
          spec.path = control::Path::waypoints(read_waypoints_csv(p.file), p.interpolation);
          break;
      }
      spec.path = checked_path(*preset, *spec.path);
    } catch (const UnreachablePath& e) {
      throw CliError(std::string("--path: ") + e.what());
    } catch (const std::invalid_argument& e) {
      throw CliError(std::string("--path: ") + e.what());
    }
  }

  SimulatedRun run(spec);
  std::ofstream csv_file;
  std::optional<db::CsvWriter> csv;
  if (!options.out.empty()) {
    csv_file.open(options.out, std::ios::binary | std::ios::trunc);
    if (!csv_file) throw CliError("cannot write '" + options.out + "'");
    csv.emplace(csv_file, preset->fmas, true);
    csv->header();
  }
  std::optional<PlotFile> plot;
  if (!options.plot.empty()) {
    FigureInfo info = simulate_trial_info(options, *preset);
    if (plan) {
      info.estimator = control::to_string(spec.estimator);
      // The steps as vertical lines, as the server's figure of a plan's trial shows them.
      for (std::size_t i = 0; i < plan->steps.size(); ++i)
        info.events.push_back({plan->steps[i].t_s, "step " + std::to_string(i)});
    }
    plot.emplace(options.plot, std::move(info), 0.0, spec.duration_s);
    if (!plot->is_open()) throw CliError("cannot write '" + options.plot + "'");
  }

  // --db: the run is stored as a trial, like one of `softarm serve` (plant "sim", the same
  // columns), in transactions of 10 000 samples.
  std::optional<db::Database> database;
  std::int64_t trial_id = 0;
  std::vector<control::Sample> batch;
  if (!options.db.empty()) {
    database.emplace(options.db, db::DatabaseOptions::second_connection());
    db::TrialInfo info;
    info.name = "simulate " + preset->name + " " + control::to_string(spec.estimator);
    if (plan)
      info.name =
          "plan " + std::filesystem::path(options.plan).stem().string() + " " + control::to_string(spec.estimator);
    if (!options.name.empty()) info.name = options.name;
    info.preset = preset->name;
    info.estimator = spec.estimator;
    info.fmas = preset->fmas;
    info.true_tip = true;
    Json config{{"gains", gains_to_json(preset->gains)},
                {"estimator", control::to_string(spec.estimator)},
                {"rbfnn", options.rbfnn},
                {"anti_windup", preset->anti_windup},
                {"shaping", preset->shaping},
                {"duration_s", spec.duration_s},
                {"source", "softarm simulate"}};
    if (spec.target_m) config["target_m"] = Json::array({spec.target_m->x(), spec.target_m->y(), spec.target_m->z()});
    if (spec.path) config["path"] = path_json(*spec.path);
    if (plan) config["plan"] = plan->json;
    if (options.force) {
      const control::Vec3& f = options.force->force_n;
      Json force{{"t0_s", options.force->t0_s}, {"force_n", Json::array({f.x(), f.y(), f.z()})}};
      if (options.force->duration_s) force["duration_s"] = *options.force->duration_s;
      config["force"] = force;
    }
    info.config_json = config.dump();
    trial_id = database->create_trial(info);
    batch.reserve(10000);
  }

  // --mcap: written as the samples come (README "Foxglove and MCAP"); not a stored trial, so
  // the state's trial_id is null.
  std::optional<FileSink> mcap_file;
  std::optional<McapTrialWriter> mcap;
  if (!options.mcap.empty()) {
    mcap_file.emplace(options.mcap);
    mcap.emplace(mcap_file->sink(), *preset, -1,
                 std::map<std::string, std::string>{{"source", "softarm simulate"},
                                                    {"preset", preset->name},
                                                    {"estimator", control::to_string(spec.estimator)},
                                                    {"fmas", std::to_string(preset->fmas)}});
  }

  const auto wall_start = std::chrono::steady_clock::now();
  auto last_progress = wall_start;
  control::Sample sample;
  while (!run.done()) {
    run.step(sample);
    if (csv) csv->row(sample);
    if (mcap && !mcap->add_sample(sample)) break;  // the file failed: reported below
    if (plot) plot->add(sample);
    if (database) {
      batch.push_back(sample);
      if (batch.size() == 10000) {
        database->insert_samples(trial_id, batch);
        batch.clear();
      }
    }
    if (!options.quiet && (sample.seq & 0x3ff) == 0) {
      const auto now = std::chrono::steady_clock::now();
      if (now - last_progress > std::chrono::milliseconds(500)) {
        last_progress = now;
        std::cerr << "\rsimulate: "
                  << static_cast<int>(100.0 * static_cast<double>(sample.seq) / static_cast<double>(run.ticks()))
                  << " % (t = " << sample.t_s << " s)" << std::flush;
      }
    }
  }
  if (csv) {
    csv->flush();
    if (!csv_file) throw CliError("error writing '" + options.out + "'");
  }
  if (mcap) {
    for (const AppliedStep& applied : run.applied_steps())
      mcap->add_event(
          "plan_step",
          Json{{"index", applied.step}, {"step", plan->steps[static_cast<std::size_t>(applied.step)].json}}.dump(),
          applied.t_s);
    mcap->finish();
    try {
      mcap_file->close();
    } catch (...) {
      mcap_file->discard();
      throw;
    }
  }
  if (plot) plot->finish();
  hardware::report_mujoco_warnings(stderr);  // the run's MuJoCo warnings, recorded by the hook
  // The safety layer latched a fault (as it would have in serve): the rest of the run was vented.
  const hardware::FaultCode fault = run.safety().fault();
  if (fault != hardware::FaultCode::kNone)
    std::cerr << "simulate: fault (" << hardware::to_string(fault) << "): " << hardware::describe(fault) << "\n";
  const double wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - wall_start).count();
  if (!options.quiet && last_progress != wall_start) std::cerr << "\rsimulate: 100 %                 \n";
  const double sim_s = static_cast<double>(run.ticks()) * run.period_s();
  const std::string metrics = metrics_json(run.metrics(), 0, sim_s, wall_s);
  if (database) {
    if (!batch.empty()) database->insert_samples(trial_id, batch);
    // Each step applied, as the server logs it.
    for (const AppliedStep& applied : run.applied_steps())
      database->add_event(
          trial_id, "plan_step",
          Json{{"index", applied.step}, {"step", plan->steps[static_cast<std::size_t>(applied.step)].json}}.dump(),
          applied.t_s);
    database->finish_trial(trial_id,
                           fault != hardware::FaultCode::kNone ? db::TrialStatus::kFault : db::TrialStatus::kCompleted,
                           metrics, 0);
    if (!options.quiet) std::cerr << "simulate: stored as trial " << trial_id << " in " << options.db << "\n";
  }
  std::cout << metrics << std::endl;
  return 0;
}

}  // namespace softarm::server
