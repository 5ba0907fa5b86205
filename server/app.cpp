#include "server/app.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <sstream>
#include <stdexcept>
#include <streambuf>

#include "control/metrics.hpp"
#include "control/presets.hpp"
#include "control/stability.hpp"
#include "control/workspace.hpp"
#include "server/cli.hpp"
#include "server/json_out.hpp"
#include "server/lab_config.hpp"
#include "hardware/hardware_plant.hpp"
#include "server/plot.hpp"
#include "server/simulation.hpp"

namespace softarm::server {
namespace {

using control::Vec3;
using namespace std::chrono_literals;

Json vec_json(const Vec3& v) { return Json::array({v.x(), v.y(), v.z()}); }

const char* status_of(int code) {
  switch (static_cast<TrialEnd>(code)) {
    case TrialEnd::kCompleted: return "completed";
    case TrialEnd::kStopped: return "stopped";
    case TrialEnd::kEstop: return "estop";
    case TrialEnd::kFault: return "fault";
  }
  return "stopped";
}

db::TrialStatus db_status_of(int code) {
  switch (static_cast<TrialEnd>(code)) {
    case TrialEnd::kCompleted: return db::TrialStatus::kCompleted;
    case TrialEnd::kStopped: return db::TrialStatus::kStopped;
    case TrialEnd::kEstop: return db::TrialStatus::kEstop;
    case TrialEnd::kFault: return db::TrialStatus::kFault;
  }
  return db::TrialStatus::kStopped;
}

// An ostream buffer that hands full chunks to a sink: exports stream, never a whole trial.
class ChunkBuf final : public std::streambuf {
 public:
  explicit ChunkBuf(const std::function<bool(std::string_view)>& sink) : sink_(sink) {
    buffer_.resize(64 * 1024);
    setp(buffer_.data(), buffer_.data() + buffer_.size());
  }
  bool ok() const { return ok_; }
  int sync() override { return flush_chunk() ? 0 : -1; }

 protected:
  int_type overflow(int_type c) override {
    if (!flush_chunk()) return traits_type::eof();
    if (!traits_type::eq_int_type(c, traits_type::eof())) sputc(traits_type::to_char_type(c));
    return traits_type::not_eof(c);
  }

 private:
  bool flush_chunk() {
    const std::ptrdiff_t n = pptr() - pbase();
    if (n > 0 && ok_) ok_ = sink_(std::string_view(pbase(), static_cast<std::size_t>(n)));
    setp(buffer_.data(), buffer_.data() + buffer_.size());
    return ok_;
  }
  const std::function<bool(std::string_view)>& sink_;
  std::vector<char> buffer_;
  bool ok_ = true;
};

}  // namespace

// Adapts the DB writer's ring to the loop: the trial id travels with every sample.
class App::Sink final : public SampleSink {
 public:
  explicit Sink(db::TrialWriter& writer) : writer_(writer) {}
  bool push(std::int64_t trial_id, const control::Sample& sample) noexcept override {
    if (writer_.current_trial() != trial_id) {
      if (writer_.current_trial() != 0) writer_.end_trial();
      writer_.begin_trial(trial_id);
    }
    return writer_.push(sample);
  }
  void trial_ended(std::int64_t trial_id) noexcept override {
    if (writer_.current_trial() != trial_id) return;
    const db::TrialEnd end = writer_.end_trial();
    last_dropped_.store(end.dropped);
    last_trial_.store(trial_id);
  }
  std::int64_t dropped_of(std::int64_t trial_id) const noexcept {
    return last_trial_.load() == trial_id ? last_dropped_.load() : 0;
  }

 private:
  db::TrialWriter& writer_;
  std::atomic<std::int64_t> last_trial_{0};
  std::atomic<std::int64_t> last_dropped_{0};
};

App::App(const AppOptions& options) : options_(options) {
  const std::optional<control::Preset> preset = control::find_preset(options.preset);
  if (!preset) throw std::invalid_argument("unknown preset '" + options.preset + "'");
  if (options.plant != "sim" && options.plant != "hardware")
    throw std::invalid_argument("--plant must be sim or hardware, not '" + options.plant + "'");
  if (options.plant == "hardware" && options.time_scale != 1.0)
    throw std::invalid_argument("--time-scale applies to the simulated plant only");
  preset_ = *preset;
  gains_ = preset_.gains;
  {
    Json points = Json::array();
    for (const control::Vec3& p : control::workspace_samples(preset_))
      points.push_back(Json::array({p.x(), p.y(), p.z()}));
    workspace_ = Json{{"fmas", preset_.fmas}, {"points_m", std::move(points)}};
  }
  db_ = std::make_unique<db::Database>(options.db_path);
  writer_ = std::make_unique<db::TrialWriter>(options.db_path);
  sink_ = std::make_unique<Sink>(*writer_);
  if (options.plant == "hardware") {
    const hardware::LabConfig lab = read_lab_config(options.config_path, preset_.fmas, hardware::default_safety(preset_));
    std::unique_ptr<hardware::HardwarePlant> plant = hardware::make_hardware_plant(lab, preset_.fmas);
    hardware_ = plant.get();
    loop_ = std::make_unique<ControlLoop>(preset_, std::move(plant), nullptr, sink_.get(), LoopOptions{1.0, false, lab.safety});
  } else {
    auto plant = std::make_unique<hardware::SimPlant>(preset_.plant, hardware::Seconds(preset_.control_period_s));
    hardware::SimPlant* sim = plant.get();
    loop_ = std::make_unique<ControlLoop>(preset_, std::move(plant), sim, sink_.get(),
                                          LoopOptions{options.time_scale, true, std::nullopt});
  }
  loop_->start();
  events_ = std::thread([this] { event_thread(); });
}

App::~App() {
  stopping_ = true;
  if (events_.joinable()) events_.join();
  loop_->stop();
  writer_->stop();
}

bool App::send(const LoopCommand& command) {
  // The ring holds 256 commands; a full ring means the loop is not running.
  for (int i = 0; i < 100; ++i) {
    if (loop_->send(command)) return true;
    std::this_thread::sleep_for(1ms);
  }
  return false;
}

void App::on_event(std::function<void(const Json&)> callback) {
  std::lock_guard lock(listeners_mutex_);
  listeners_.push_back(std::move(callback));
}

void App::emit(const Json& event) {
  std::vector<std::function<void(const Json&)>> listeners;
  {
    std::lock_guard lock(listeners_mutex_);
    listeners = listeners_;
  }
  for (const auto& listener : listeners) listener(event);
}

void App::event_thread() {
  while (!stopping_) {
    LoopEvent e;
    bool any = false;
    while (loop_->next_event(e)) {
      any = true;
      if (e.kind == LoopEvent::Kind::kTrialEnded) {
        finish_trial(e);
      } else {
        Json event{{"type", "event"}, {"t_s", e.t_s}};
        Json payload = Json::object();
        switch (e.kind) {
          case LoopEvent::Kind::kTrialEnded: break;  // above
          case LoopEvent::Kind::kEstop: event["event"] = "estop"; break;
          case LoopEvent::Kind::kEstopReset:
            event["event"] = "estop";
            payload = Json{{"reset", true}};
            break;
          case LoopEvent::Kind::kFault: {
            const auto code = static_cast<hardware::FaultCode>(e.code);
            event["event"] = "fault";
            payload = Json{{"code", hardware::to_string(code)}, {"message", hardware::describe(code)}};
            break;
          }
          case LoopEvent::Kind::kHold:
            event["event"] = "safety";
            payload = Json{{"state", "hold"}, {"message", "tracker frames are stale: pressures held, estimators frozen"}};
            break;
          case LoopEvent::Kind::kHoldEnded:
            event["event"] = "safety";
            payload = Json{{"state", "ok"}, {"message", "tracker frames are fresh again"}};
            break;
        }
        if (e.trial_id >= 0) event["trial_id"] = e.trial_id;
        for (const auto& [key, value] : payload.items()) event[key] = value;
        {
          std::lock_guard lock(db_mutex_);
          db_->add_event(e.trial_id >= 0 ? std::optional<std::int64_t>(e.trial_id) : std::nullopt,
                         event["event"].get<std::string>(), payload.dump(), e.t_s);
        }
        emit(event);
      }
    }
    if (!any) std::this_thread::sleep_for(5ms);
  }
}

void App::finish_trial(const LoopEvent& e) {
  writer_->flush();
  const std::int64_t dropped = sink_->dropped_of(e.trial_id);
  control::MetricsAccumulator metrics(control::regulated_axes(preset_));
  bool first = true;
  double first_t = 0.0, last_t = 0.0;  // plant time: on hardware it follows the measured periods
  std::int64_t count = 0;
  std::vector<std::uint8_t> plot_summary;
  {
    // Its own connection: a long trial's pass does not hold up the API's use of db_.
    db::DatabaseOptions db_options;
    db_options.recover_running = false;
    db::Database reader(options_.db_path, db_options);
    std::optional<PlotAccumulator> summary;
    const std::optional<std::pair<double, double>> range = reader.time_range(e.trial_id);
    if (range && reader.sample_count(e.trial_id) >= options_.plot_summary_min_samples)
      summary.emplace(range->first, range->second, kPlotSummaryColumns);
    count = reader.for_each_sample(e.trial_id, [&](const control::Sample& s) {
      if (summary) summary->add(s);
      if (first) {
        metrics.start(s.t_s, s.tip_m, s.target_m);
        first_t = last_t = s.t_s - preset_.control_period_s;
        first = false;
      }
      double effort = 0.0;
      for (int j = 0; j < s.fmas; ++j) effort += s.command[j].u * s.command[j].u;
      metrics.add(s.t_s, s.t_s - last_t, s.tip_m, s.target_m, effort);
      last_t = s.t_s;
    });
    if (summary) plot_summary = summary->to_bytes();
  }
  const double sim_s = last_t - first_t;  // count periods on the simulated plant
  const std::string metrics_text = metrics_json(metrics.result(), dropped, sim_s, e.wall_s);
  {
    // A client that sees the trial finished may start the next one and read its figure at once:
    // the stored copy goes in first, and the status changes in the database and here together
    // (mutex_ before db_mutex_, the order post_trial takes them in).
    std::lock_guard lock(mutex_);
    std::lock_guard db_lock(db_mutex_);
    if (!plot_summary.empty()) db_->put_trial_blob(e.trial_id, "plot_summary", plot_summary);
    db_->finish_trial(e.trial_id, db_status_of(e.code), metrics_text, dropped);
    db_->add_event(e.trial_id, std::string("trial_") + status_of(e.code), "{}", e.t_s);
    if (running_trial_ == e.trial_id) running_trial_ = -1;
  }
  trial_done_.notify_all();
  emit(Json{{"type", "event"}, {"event", "trial"}, {"trial_id", e.trial_id}, {"status", status_of(e.code)},
            {"samples", count}, {"dropped_samples", dropped}});
}

Json App::health() {
  return Json{{"status", "ok"}, {"version", kVersion}, {"preset", preset_.name}, {"plant", options_.plant}};
}

Json App::state_json(const LoopState& state, const control::Preset& preset) {
  const control::Sample& s = state.sample;
  Json segments = Json::array();
  for (int j = 0; j < preset.fmas; ++j) {
    const control::FmaEstimate& e = s.fma[j];
    const control::FmaCommand& c = s.command[j];
    segments.push_back(Json{{"theta_rad", e.theta_rad}, {"phi_rad", e.phi_rad}, {"theta_hat_rad", e.theta_hat_rad},
                            {"phi_hat_rad", e.phi_hat_rad}, {"u", c.u}, {"delta_hat", e.delta_hat},
                            {"pressure_kpa", Json::array({c.pressure_kpa[0], c.pressure_kpa[1], c.pressure_kpa[2]})}});
  }
  Json out{{"type", "state"},
           {"seq", state.ticks},
           {"t_s", s.t_s},
           {"trial_id", state.trial_id >= 0 ? Json(state.trial_id) : Json(nullptr)},
           {"mode", control::to_string(s.mode)},
           {"estimator", control::to_string(s.estimator)},
           {"tip_m", vec_json(s.tip_m)},
           {"target_m", vec_json(s.target_m)},
           {"segments", segments},
           {"loop", Json{{"rate_hz", state.rate_hz}, {"overruns", state.overruns}, {"stamp_s", state.stamp_s},
                         {"realtime_priority", state.realtime_priority}}}};
  out["true_tip_m"] = s.has_true_tip ? vec_json(s.true_tip_m) : Json(nullptr);
  out["tracker_frame_age_s"] = state.frame_age_s;
  out["force_active"] = state.force_active;
  out["safety"] = hardware::to_string(state.safety);
  out["fault"] = state.fault == hardware::FaultCode::kNone ? Json(nullptr) : Json(hardware::to_string(state.fault));
  return out;
}

Json App::state() { return state_json(loop_->state(), preset_); }

Json App::workspace() { return workspace_; }

Json App::config() {
  std::lock_guard lock(mutex_);
  Json regulated = Json::array();
  const char* axis[3] = {"x", "y", "z"};
  for (int c = 0; c < preset_.channel_count; ++c) regulated.push_back(axis[preset_.channels[c].coordinate]);
  const control::RbfnnParams& r = rbfnn_set_ == "paper" ? preset_.rbfnn_paper : preset_.rbfnn_default;
  return Json{
      {"preset", preset_.name},
      {"description", preset_.description},
      {"plant", options_.plant},
      {"fmas", preset_.fmas},
      {"regulated", regulated},
      {"mapping", preset_.mapping == control::MappingKind::kJacobian ? "jacobian" : "decoupled"},
      {"gains", gains_to_json(gains_)},
      {"estimator", control::to_string(estimator_)},
      {"rbfnn", Json{{"set", r.name}, {"neurons", r.neurons}, {"width", r.width}, {"first_batch", r.first_batch},
                     {"batch", r.batch}, {"window", r.window}, {"normalise", r.normalise}}},
      {"limits", Json{{"theta_min_rad", preset_.limits.theta_min_rad}, {"theta_max_rad", preset_.limits.theta_max_rad},
                      {"phi_min_rad", preset_.limits.phi_min_rad}, {"phi_max_rad", preset_.limits.phi_max_rad},
                      {"p_max_kpa", preset_.limits.p_max_kpa}}},
      {"model", Json{{"n", preset_.model.n}, {"k", preset_.model.k}, {"r", preset_.model.r},
                     {"u_unit_kpa", preset_.model.u_unit_kpa}, {"length_m", preset_.model.length_m}}},
      {"rest_tip_m", vec_json(control::rest_tip(preset_))},
      {"control_period_s", preset_.control_period_s},
      {"state_rate_hz", options_.state_rate_hz},
      {"time_scale", options_.time_scale},
  };
}

control::StabilityReport App::report_for(const control::Gains& gains) const {
  return control::stability_report(gains, preset_.model, preset_.sigma_min, preset_.sigma_dot_max);
}

std::optional<ApiResult> App::merge_gains(const GainsRequest& request, control::Gains& out) {
  std::lock_guard lock(mutex_);
  try {
    out = apply_gains(gains_, request.gains);
  } catch (const std::exception& e) {
    return api_error(422, "invalid_value", e.what());
  }
  return std::nullopt;
}

Json App::stability() {
  std::lock_guard lock(mutex_);
  return stability_report_to_json(report_for(gains_));
}

ApiResult App::stability_of(const GainsRequest& proposed) {
  control::Gains gains;
  if (std::optional<ApiResult> refused = merge_gains(proposed, gains)) return *refused;
  Json report = stability_report_to_json(report_for(gains));
  report["gains"] = gains_to_json(gains);
  return ApiResult{200, std::move(report)};
}

ApiResult App::put_gains(const GainsRequest& request) {
  control::Gains gains;
  if (std::optional<ApiResult> refused = merge_gains(request, gains)) return *refused;
  const control::StabilityReport report = report_for(gains);
  if (!report.ok && !request.force) {
    return api_error(422, "unstable_gains",
                     "the gains fail the stability conditions (23); send \"force\": true to apply them anyway",
                     Json{{"report", stability_report_to_json(report)}});
  }
  LoopCommand c;
  c.kind = LoopCommand::Kind::kGains;
  c.gains = gains;
  if (!send(c)) return api_error(503, "loop_busy", "the control loop did not take the command");
  {
    std::lock_guard lock(mutex_);
    gains_ = gains;
  }
  emit(Json{{"type", "event"}, {"event", "gains"}, {"gains", gains_to_json(gains)}, {"forced", !report.ok}});
  return ApiResult{200, Json{{"gains", gains_to_json(gains)}, {"forced", !report.ok}, {"stability", stability_report_to_json(report)}}};
}

ApiResult App::put_estimator(const EstimatorRequest& request) {
  LoopCommand c;
  c.kind = LoopCommand::Kind::kEstimator;
  c.estimator = request.estimator;
  std::string set;
  {
    std::lock_guard lock(mutex_);
    set = request.rbfnn.value_or(rbfnn_set_);
    // A new set starts a fresh network (its data is cleared); the same set keeps what it learnt.
    if (set != rbfnn_set_) c.rbfnn_set = set == "paper" ? 1 : 0;
    if (!send(c)) return api_error(503, "loop_busy", "the control loop did not take the command");
    estimator_ = request.estimator;
    rbfnn_set_ = set;
  }
  Json body{{"estimator", control::to_string(request.estimator)}, {"rbfnn", set}};
  emit(Json{{"type", "event"}, {"event", "estimator"}, {"estimator", body["estimator"]}, {"rbfnn", set}});
  return ApiResult{200, std::move(body)};
}

ApiResult App::post_target(const TargetRequest& request) {
  CheckedTarget target;
  try {
    target = checked_target(preset_, {request.target_m.x(), request.target_m.y(), request.target_m.z()});
  } catch (const UnreachableTarget& e) {
    return api_error(422, "unreachable", e.what(), Json{{"nearest_m", vec_json(e.nearest_m)}});
  } catch (const std::invalid_argument& e) {
    return api_error(422, "invalid_value", e.what());
  }
  LoopCommand c;
  c.kind = LoopCommand::Kind::kTarget;
  c.vec = target.target_m;
  c.joints = target.joints;
  c.has_joints = true;
  if (!send(c)) return api_error(503, "loop_busy", "the control loop did not take the command");
  return ApiResult{200, Json{{"target_m", vec_json(target.target_m)}}};
}

ApiResult App::post_trial(const TrialRequest& request) {
  std::optional<CheckedTarget> target;
  if (request.target_m) {
    try {
      target = checked_target(preset_, {request.target_m->x(), request.target_m->y(), request.target_m->z()});
    } catch (const UnreachableTarget& e) {
      return api_error(422, "unreachable", e.what(), Json{{"nearest_m", vec_json(e.nearest_m)}});
    } catch (const std::invalid_argument& e) {
      return api_error(422, "invalid_value", e.what());
    }
  }
  const LoopState now = loop_->state();
  if (now.sample.mode == control::Mode::kEstop || now.sample.mode == control::Mode::kFault)
    return api_error(409, "estop", "the robot is stopped (e-stop or fault); reset it first");
  std::lock_guard lock(mutex_);
  if (running_trial_ >= 0)
    return api_error(409, "trial_running", "trial " + std::to_string(running_trial_) + " is running",
                     Json{{"trial_id", running_trial_}});
  Json config{{"gains", gains_to_json(gains_)},
              {"estimator", control::to_string(request.estimator)},
              {"rbfnn", rbfnn_set_},
              {"reset", request.reset},
              {"time_scale", options_.time_scale}};
  if (target) config["target_m"] = vec_json(target->target_m);
  if (request.duration_s) config["duration_s"] = *request.duration_s;
  db::TrialInfo info;
  info.name = request.name;
  info.preset = preset_.name;
  info.plant = options_.plant;
  info.estimator = request.estimator;
  info.fmas = preset_.fmas;
  info.true_tip = options_.plant == "sim";  // only the simulated plant knows its true tip (SPEC §6)
  info.config_json = config.dump();
  std::int64_t id = 0;
  {
    std::lock_guard db_lock(db_mutex_);
    id = db_->create_trial(info);
  }
  LoopCommand c;
  c.kind = LoopCommand::Kind::kTrialStart;
  c.trial_id = id;
  c.estimator = request.estimator;
  c.reset = request.reset;
  c.duration_s = request.duration_s.value_or(0.0);
  if (target) {
    c.vec = target->target_m;
    c.joints = target->joints;
    c.has_joints = true;
  }
  if (!loop_->send(c)) return api_error(503, "loop_busy", "the control loop did not take the command");
  running_trial_ = id;
  const bool switched = estimator_ != request.estimator;
  estimator_ = request.estimator;
  emit(Json{{"type", "event"}, {"event", "trial"}, {"trial_id", id}, {"status", "running"}, {"name", request.name}});
  if (switched)  // a trial may switch the estimator: clients hear of it as of any other switch
    emit(Json{{"type", "event"}, {"event", "estimator"}, {"estimator", control::to_string(estimator_)}, {"rbfnn", rbfnn_set_}});
  return ApiResult{201, Json{{"id", id}}};
}

Json App::trial_json(const db::TrialRecord& trial) {
  Json out = Json::parse(db::to_json(trial));
  return out;
}

ApiResult App::stop_trial(std::int64_t id) {
  std::optional<db::TrialRecord> trial;
  {
    std::lock_guard lock(db_mutex_);
    trial = db_->get_trial(id);
  }
  if (!trial) return api_error(404, "not_found", "no trial " + std::to_string(id));
  {
    std::unique_lock lock(mutex_);
    if (running_trial_ != id) return api_error(409, "not_running", "trial " + std::to_string(id) + " is not running");
    LoopCommand c;
    c.kind = LoopCommand::Kind::kTrialStop;
    c.trial_id = id;
    if (!loop_->send(c)) return api_error(503, "loop_busy", "the control loop did not take the command");
    // The metrics are computed from the stored samples once the writer has them all.
    if (!trial_done_.wait_for(lock, 10s, [&] { return running_trial_ != id; }))
      return api_error(504, "timeout", "the trial did not end in time");
  }
  return get_trial(id);
}

ApiResult App::list_trials(const TrialPage& page) {
  std::vector<db::TrialRecord> all;
  {
    std::lock_guard lock(db_mutex_);
    all = db_->list_trials();
  }
  std::size_t end = all.size();
  if (page.before) end = std::lower_bound(all.begin(), all.end(), *page.before,
                                          [](const db::TrialRecord& t, std::int64_t id) { return t.id < id; }) - all.begin();
  const std::size_t begin = end > static_cast<std::size_t>(page.limit) ? end - static_cast<std::size_t>(page.limit) : 0;
  Json out = Json::array();
  for (std::size_t i = begin; i < end; ++i) out.push_back(trial_json(all[i]));
  return ApiResult{200, Json{{"trials", out},
                             {"total", all.size()},
                             {"next_before", begin > 0 ? Json(all[begin].id) : Json(nullptr)}}};
}

ApiResult App::get_trial(std::int64_t id) {
  std::lock_guard lock(db_mutex_);
  const std::optional<db::TrialRecord> trial = db_->get_trial(id);
  if (!trial) return api_error(404, "not_found", "no trial " + std::to_string(id));
  Json out = trial_json(*trial);
  out["samples"] = db_->sample_count(id);
  return ApiResult{200, out};
}

ApiResult App::delete_trial(std::int64_t id) {
  {
    std::lock_guard lock(mutex_);
    if (running_trial_ == id) return api_error(409, "trial_running", "stop trial " + std::to_string(id) + " first");
  }
  std::lock_guard lock(db_mutex_);
  if (!db_->delete_trial(id)) return api_error(404, "not_found", "no trial " + std::to_string(id));
  return ApiResult{200, Json{{"deleted", id}}};
}

ApiResult App::post_disturbance(const DisturbanceRequest& request) {
  if (options_.plant != "sim") return api_error(409, "not_simulated", "disturbances act on the simulated plant only");
  LoopCommand c;
  c.kind = LoopCommand::Kind::kForce;
  c.vec = request.force_n;
  c.duration_s = request.duration_s;
  if (!send(c)) return api_error(503, "loop_busy", "the control loop did not take the command");
  return ApiResult{200, Json{{"force_n", vec_json(request.force_n)}, {"duration_s", request.duration_s}}};
}

ApiResult App::post_estop() {
  loop_->request_estop();
  return ApiResult{200, Json{{"mode", "estop"}}};
}

ApiResult App::post_estop_reset() {
  LoopCommand c;
  c.kind = LoopCommand::Kind::kEstopReset;
  // The loop sends the reset event if it was stopped; the answer gives the mode it left.
  if (!loop_->send_and_wait(c, 1s)) return api_error(503, "loop_busy", "the control loop did not take the command");
  return ApiResult{200, Json{{"mode", control::to_string(loop_->state().sample.mode)}}};
}

std::string App::metrics_text() {
  const LoopState s = loop_->state();
  const db::TrialWriterStats w = writer_->stats();
  std::ostringstream out;
  out << "# HELP softarm_loop_period_seconds Measured control loop period (sim time).\n"
      << "# TYPE softarm_loop_period_seconds histogram\n";
  std::int64_t cumulative = 0;
  for (int b = 0; b < kPeriodBuckets - 1; ++b) {
    cumulative += s.period_histogram[b];
    out << "softarm_loop_period_seconds_bucket{le=\"" << kPeriodBucketEdges_s[b] << "\"} " << cumulative << "\n";
  }
  cumulative += s.period_histogram[kPeriodBuckets - 1];
  out << "softarm_loop_period_seconds_bucket{le=\"+Inf\"} " << cumulative << "\n"
      << "softarm_loop_period_seconds_sum " << s.period_sum_s << "\n"
      << "softarm_loop_period_seconds_count " << cumulative << "\n"
      << "# HELP softarm_loop_overruns_total Control cycles missed and skipped.\n"
      << "# TYPE softarm_loop_overruns_total counter\n"
      << "softarm_loop_overruns_total " << s.overruns << "\n"
      << "# HELP softarm_loop_ticks_total Control cycles run.\n# TYPE softarm_loop_ticks_total counter\n"
      << "softarm_loop_ticks_total " << s.ticks << "\n"
      << "# HELP softarm_loop_events_dropped_total Loop events the full event ring could not take.\n"
      << "# TYPE softarm_loop_events_dropped_total counter\n"
      << "softarm_loop_events_dropped_total " << s.events_dropped << "\n"
      << "# HELP softarm_db_queue_depth Samples waiting for the DB writer.\n# TYPE softarm_db_queue_depth gauge\n"
      << "softarm_db_queue_depth " << w.queue_depth << "\n"
      << "# HELP softarm_db_samples_written_total Samples committed.\n# TYPE softarm_db_samples_written_total counter\n"
      << "softarm_db_samples_written_total " << w.written << "\n"
      << "# HELP softarm_db_samples_dropped_total Samples the writer could not keep.\n"
      << "# TYPE softarm_db_samples_dropped_total counter\n"
      << "softarm_db_samples_dropped_total " << w.dropped << "\n"
      << "# HELP softarm_safety_state Safety layer: 0 ok, 1 hold (stale tracker), 2 fault.\n"
      << "# TYPE softarm_safety_state gauge\n"
      << "softarm_safety_state " << static_cast<int>(s.safety) << "\n";
  if (hardware_ != nullptr) {
    // The drivers' own counters (all monotonic) and health, by device.
    struct Device {
      const char* name;
      const hardware::DeviceCounters& c;
      hardware::DeviceHealth health;
    };
    const Device devices[] = {{"tracker", hardware_->tracker().counters(), hardware_->tracker().health()},
                              {"pressure", hardware_->output().counters(), hardware_->output().health()}};
    const std::pair<const char*, std::atomic<std::uint64_t> hardware::DeviceCounters::*> counters[] = {
        {"frames", &hardware::DeviceCounters::frames},           {"crc_errors", &hardware::DeviceCounters::crc_errors},
        {"timeouts", &hardware::DeviceCounters::timeouts},       {"retries", &hardware::DeviceCounters::retries},
        {"device_errors", &hardware::DeviceCounters::device_errors}, {"reconnects", &hardware::DeviceCounters::reconnects},
        {"skipped", &hardware::DeviceCounters::skipped}};
    for (const auto& [counter, member] : counters) {
      out << "# TYPE softarm_device_" << counter << "_total counter\n";
      for (const Device& d : devices)
        out << "softarm_device_" << counter << "_total{device=\"" << d.name << "\"} " << (d.c.*member).load() << "\n";
    }
    out << "# HELP softarm_device_ok 1 while the device driver reports ok.\n# TYPE softarm_device_ok gauge\n";
    for (const Device& d : devices)
      out << "softarm_device_ok{device=\"" << d.name << "\",health=\"" << hardware::to_string(d.health) << "\"} "
          << (d.health == hardware::DeviceHealth::kOk ? 1 : 0) << "\n";
  }
  return out.str();
}

ApiResult App::export_samples(std::int64_t id, std::string_view format,
                              const std::function<bool(std::string_view chunk)>& sink) {
  if (format != "csv" && format != "json") return api_error(404, "not_found", "samples come as .csv or .json");
  // A connection of its own: a long download never holds up the API's database.
  db::DatabaseOptions options;
  options.recover_running = false;
  db::Database reader(options_.db_path, options);
  if (!reader.get_trial(id)) return api_error(404, "not_found", "no trial " + std::to_string(id));
  ChunkBuf buffer(sink);
  std::ostream out(&buffer);
  bool found = true;
  try {
    found = format == "csv" ? reader.export_csv(id, out) : reader.export_json(id, out);
    out.flush();
  } catch (const std::exception&) {
    // The sink stopped the download (the client went away): the writer's stream failed on
    // purpose. Anything else is a real error.
    if (buffer.ok()) throw;
  }
  if (!found) return api_error(404, "not_found", "no trial " + std::to_string(id));
  return ApiResult{200, Json::object()};
}

TrialInfo App::plot_trial_info(const db::TrialRecord& trial, std::int64_t id) const {
  TrialInfo info;
  info.name = trial.name.empty() ? "trial " + std::to_string(id) : trial.name;
  info.preset = trial.preset;
  info.estimator = control::to_string(trial.estimator);
  // The trial's own preset: `softarm simulate --db` may have stored one of another preset.
  const control::Preset preset = control::find_preset(trial.preset).value_or(preset_);
  info.axes = control::regulated_axes(preset);
  info.u_unit = preset.plant.regulator.enabled ? "kPa" : "model units";
  return info;
}

ApiResult App::plot_png(std::int64_t id, const std::map<std::string, std::string>& query, std::string& png) {
  PlotOptions options;
  std::vector<std::int64_t> ids{id};
  try {
    for (const auto& [key, value] : query) {
      if (key == "signals") options.signals = parse_plot_signals(value);
      else if (key == "width") options.width_px = std::stoi(value);
      else if (key == "height") options.height_px = std::stoi(value);
      else if (key == "compare") ids.push_back(std::stoll(value));
      else if (key != "token") return api_error(400, "bad_request", "unknown query parameter '" + key + "'");
    }
    validate(options);
  } catch (const std::exception& e) {
    return api_error(422, "invalid_value", std::string("plot: ") + e.what());
  }
  db::DatabaseOptions db_options;
  db_options.recover_running = false;
  db::Database reader(options_.db_path, db_options);
  std::vector<std::unique_ptr<PlotAccumulator>> data;
  std::vector<PlotTrial> trials;
  for (std::int64_t trial_id : ids) {
    const std::optional<db::TrialRecord> trial = reader.get_trial(trial_id);
    if (!trial) return api_error(404, "not_found", "no trial " + std::to_string(trial_id));
    // A finished long trial has its decimated copy: no pass over the samples.
    if (trial->status != db::TrialStatus::kRunning && options.width_px <= kPlotSummaryColumns) {
      if (const auto bytes = reader.trial_blob(trial_id, "plot_summary")) {
        if (std::optional<PlotAccumulator> summary = PlotAccumulator::from_bytes(*bytes)) {
          data.push_back(std::make_unique<PlotAccumulator>(std::move(*summary)));
          trials.push_back(PlotTrial{data.back().get(), plot_trial_info(*trial, trial_id)});
          continue;
        }
      }
    }
    // The time range first (from the two ends of the trial), so the accumulator keeps O(width)
    // per signal in the one pass over the samples.
    const std::optional<std::pair<double, double>> range = reader.time_range(trial_id);
    if (!range) return api_error(409, "no_samples", "trial " + std::to_string(trial_id) + " has no samples yet");
    const auto [t0, t1] = *range;
    data.push_back(std::make_unique<PlotAccumulator>(t0, std::max(t1, t0 + 1e-3), options.width_px,
                                                     std::span<const PlotSignal>(options.signals)));
    PlotAccumulator& acc = *data.back();
    reader.for_each_sample(trial_id, [&](const control::Sample& s) { acc.add(s); });
    trials.push_back(PlotTrial{&acc, plot_trial_info(*trial, trial_id)});
  }
  try {
    const PlotFigure figure =
        trials.size() == 1 ? render_plot(*trials[0].data, trials[0].info, options)
                           : render_comparison(trials, "trials " + std::to_string(ids[0]) + " and " + std::to_string(ids[1]), options);
    png.assign(figure.png.begin(), figure.png.end());
  } catch (const std::invalid_argument& e) {
    return api_error(422, "invalid_value", std::string("plot: ") + e.what());
  }
  return ApiResult{200, Json::object()};
}

}  // namespace softarm::server
