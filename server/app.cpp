#include "server/app.hpp"

#include <sys/statvfs.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <iostream>
#include <limits>
#include <sstream>
#include <stdexcept>
#include <streambuf>

#include "control/metrics.hpp"
#include "control/presets.hpp"
#include "control/rbfnn.hpp"
#include "control/stability.hpp"
#include "control/workspace.hpp"
#include "hardware/hardware_plant.hpp"
#include "hardware/sim_plant.hpp"
#include "server/cli.hpp"
#include "server/json_out.hpp"
#include "server/lab_config.hpp"
#include "server/mcap_export.hpp"
#include "server/plot.hpp"
#include "server/prometheus.hpp"
#include "server/simulation.hpp"
#include "server/trial_figure.hpp"
#include "server/tune.hpp"

namespace softarm::server {
namespace {

using control::Vec3;
using namespace std::chrono_literals;

Json vec_json(const Vec3& v) { return Json::array({v.x(), v.y(), v.z()}); }

db::TrialStatus db_status_of(int code) {
  switch (static_cast<TrialOutcome>(code)) {
    case TrialOutcome::kCompleted: return db::TrialStatus::kCompleted;
    case TrialOutcome::kStopped: return db::TrialStatus::kStopped;
    case TrialOutcome::kEstop: return db::TrialStatus::kEstop;
    case TrialOutcome::kFault: return db::TrialStatus::kFault;
    case TrialOutcome::kFailed: return db::TrialStatus::kFailed;
  }
  return db::TrialStatus::kStopped;
}

// ISO-8601 UTC with milliseconds, as the database writes its time stamps.
std::string iso_now() {
  const auto now = std::chrono::system_clock::now();
  const std::time_t seconds = std::chrono::system_clock::to_time_t(now);
  const auto ms = std::chrono::duration_cast<std::chrono::milliseconds>(now.time_since_epoch()).count() % 1000;
  std::tm utc{};
  gmtime_r(&seconds, &utc);
  char text[64];
  std::snprintf(text, sizeof text, "%04d-%02d-%02dT%02d:%02d:%02d.%03dZ", utc.tm_year + 1900, utc.tm_mon + 1,
                utc.tm_mday, utc.tm_hour, utc.tm_min, utc.tm_sec, static_cast<int>(ms));
  return text;
}

std::string json_number(double value) { return Json(value).dump(); }

// "3.2 MiB"
std::string mib(std::uint64_t bytes) {
  char text[32];
  std::snprintf(text, sizeof text, "%.1f MiB", static_cast<double>(bytes) / (1024.0 * 1024.0));
  return text;
}

// A whole number as the plot query takes it: digits only (a sign for none), nothing after.
std::optional<long long> strict_integer(const std::string& text) {
  if (text.empty() || text.size() > 18) return std::nullopt;
  long long value = 0;
  for (const char c : text) {
    if (c < '0' || c > '9') return std::nullopt;
    value = value * 10 + (c - '0');
  }
  return value;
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

// checked_target with its refusals as the API gives them: 422 unreachable (with nearest_m) or
// 422 invalid_value. `prefix` starts the message and `details` goes into the error (tune's
// targets_m[i]).
std::optional<ApiResult> check_api_target(const control::Preset& preset, const control::Vec3& target_m,
                                          CheckedTarget& out, const std::string& prefix = {},
                                          Json details = Json::object()) {
  try {
    out = checked_target(preset, {target_m.x(), target_m.y(), target_m.z()});
    return std::nullopt;
  } catch (const UnreachableTarget& e) {
    details["nearest_m"] = vec_json(e.nearest_m);
    return api_error(422, "unreachable", prefix + e.what(), std::move(details));
  } catch (const std::invalid_argument& e) {
    return api_error(422, "invalid_value", prefix + e.what(), std::move(details));
  }
}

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

// The decimated copy of each trial for its figure, built on the writer thread from the samples
// as they commit (so it covers exactly what is stored, and ending a trial costs no pass over
// them); handed over once the writer has passed the trial's end marker.
class App::Summaries final : public db::CommitObserver {
 public:
  // Twice the widest figure the copy serves. The range starts as long as the shortest trial
  // that keeps a copy, so a kept copy has, after trimming, kPlotSummaryColumns bins or more.
  static constexpr int kColumns = 2 * kPlotSummaryColumns;

  Summaries(std::int64_t min_samples, double period_s)
      : min_samples_(min_samples), initial_span_s_(std::max(1.0, static_cast<double>(min_samples)) * period_s) {}

  void committed(std::int64_t trial_id, const control::Sample& sample) noexcept override {
    try {
      if (trial_id != trial_ || !current_) {
        current_.emplace(PlotAccumulator::growing(sample.t_s, initial_span_s_, kColumns));
        trial_ = trial_id;
      }
      current_->add(sample);
    } catch (const std::exception&) {
      current_.reset();  // no copy for this trial: its figure reads the samples
    }
  }

  void trial_closed(std::int64_t trial_id) noexcept override {
    std::vector<std::uint8_t> bytes;
    try {
      if (trial_id == trial_ && current_ && current_->samples() >= min_samples_) bytes = current_->trimmed().to_bytes();
    } catch (const std::exception&) {
      bytes.clear();
    }
    current_.reset();
    trial_ = 0;
    std::lock_guard lock(mutex_);
    ready_[trial_id] = std::move(bytes);
  }

  // The copy of a closed trial (empty: too short for one), or nullopt if the writer has not
  // passed its end yet.
  std::optional<std::vector<std::uint8_t>> take(std::int64_t trial_id) {
    std::lock_guard lock(mutex_);
    const auto it = ready_.find(trial_id);
    if (it == ready_.end()) return std::nullopt;
    std::vector<std::uint8_t> bytes = std::move(it->second);
    ready_.erase(it);
    return bytes;
  }

 private:
  const std::int64_t min_samples_;
  const double initial_span_s_;
  // writer thread
  std::int64_t trial_ = 0;
  std::optional<PlotAccumulator> current_;
  std::mutex mutex_;
  std::map<std::int64_t, std::vector<std::uint8_t>> ready_;
};

App::App(const AppOptions& options) : options_(options) {
  const std::optional<control::Preset> preset = control::find_preset(options.preset);
  if (!preset) throw std::invalid_argument("unknown preset '" + options.preset + "'");
  if (options.plant != "sim" && options.plant != "hardware")
    throw std::invalid_argument("--plant must be sim or hardware, not '" + options.plant + "'");
  if (options.plant == "hardware" && options.time_scale != 1.0)
    throw std::invalid_argument("--time-scale applies to the simulated plant only");
  preset_ = *preset;
  if (options.shaping) preset_.shaping = *options.shaping;
  gains_ = preset_.gains;
  anti_windup_ = preset_.anti_windup;
  shaping_ = preset_.shaping;
  {
    Json points = Json::array();
    for (const control::Vec3& p : control::workspace_samples(preset_))
      points.push_back(Json::array({p.x(), p.y(), p.z()}));
    workspace_ = Json{{"fmas", preset_.fmas}, {"points_m", std::move(points)}};
  }
  // Before the database opens: a second server must not run crash recovery on the first's
  // running trial.
  lock_ = std::make_unique<db::DatabaseLock>(options.db_path);
  if (!lock_->held()) std::cerr << "softarm: warning: " << lock_->problem() << "\n";
  db_ = std::make_unique<db::Database>(options.db_path);
  read_only_ = db_->read_only();
  if (read_only_) {
    std::cerr << "softarm: warning: " << options.db_path.string()
              << " opened read-only (its permissions or file system): stored trials can be read, no trial can start\n";
  }
  summaries_ = std::make_unique<Summaries>(options.plot_summary_min_samples, preset_.control_period_s);
  db::TrialWriterOptions writer_options;
  writer_options.observer = summaries_.get();
  writer_ = std::make_unique<db::TrialWriter>(options.db_path, writer_options);
  sink_ = std::make_unique<Sink>(*writer_);
  if (options.plant == "hardware") {
    const hardware::LabConfig lab =
        read_lab_config(options.config_path, preset_.fmas, hardware::default_safety(preset_));
    if (!lab.modbus.module_watchdog) {
      std::cerr << "softarm: warning: " << options.config_path.string()
                << " sets no pressure.module_watchdog: if this process dies, the chambers keep their last pressures\n";
    }
    std::unique_ptr<hardware::HardwarePlant> plant = hardware::make_hardware_plant(lab, preset_.fmas);
    hardware_ = plant.get();
    loop_ = std::make_unique<ControlLoop>(preset_, std::move(plant), nullptr, sink_.get(),
                                          LoopOptions{1.0, false, lab.safety});
  } else {
    auto plant = std::make_unique<hardware::SimPlant>(preset_.plant, hardware::Seconds(preset_.control_period_s));
    hardware::SimPlant* sim = plant.get();
    loop_ = std::make_unique<ControlLoop>(preset_, std::move(plant), sim, sink_.get(),
                                          LoopOptions{options.time_scale, true, std::nullopt});
  }
  check_storage(std::chrono::steady_clock::now());
  loop_->start();
  records_writer_ = std::thread([this] { records_thread(); });
  events_ = std::thread([this] { event_thread(); });
  tune_ = std::make_unique<TuneJob>([this](const Json& event) { emit(event); });
}

App::~App() {
  shutdown();
  loop_->stop();
  writer_->stop();
}

void App::shutdown(std::chrono::milliseconds timeout) {
  std::lock_guard once(shutdown_mutex_);
  if (shut_down_) return;
  shut_down_ = true;
  if (tune_) tune_->stop();  // a tune in progress ends within a simulated second of each run
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  {
    std::unique_lock lock(trials_mutex_);
    const std::int64_t id = running_trial_;
    if (id >= 0) {
      LoopCommand c;
      c.kind = LoopCommand::Kind::kTrialStop;
      c.trial_id = id;
      lock.unlock();
      const bool sent = send(c);
      lock.lock();
      if (sent) trial_done_.wait_until(lock, deadline, [&] { return running_trial_ != id; });
    }
  }
  stopping_ = true;
  if (events_.joinable()) events_.join();  // it hands over the loop's last events first
  {
    std::lock_guard lock(records_mutex_);
    records_stop_ = true;
    records_deadline_ = std::max(deadline, std::chrono::steady_clock::now() + std::chrono::seconds(1));
  }
  records_cv_.notify_all();
  if (records_writer_.joinable()) records_writer_.join();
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
  for (const auto& listener : listeners) {
    try {
      listener(event);
    } catch (const std::exception& e) {
      std::cerr << "softarm: event listener: " << e.what() << "\n";
    }
  }
}

void App::enqueue(Record record) {
  // Bounded: with the database down, a flapping tracker must not grow this without end. Trial
  // ends are always kept (each needs an operator or a trial to happen).
  constexpr std::size_t kMaxRecords = 4096;
  if (read_only_) {
    records_dropped_.fetch_add(1);  // nothing can be logged (trials cannot start either)
    return;
  }
  {
    std::lock_guard lock(records_mutex_);
    if (record.kind == Record::Kind::kEvent && records_.size() >= kMaxRecords) {
      records_dropped_.fetch_add(1);
      return;
    }
    records_.push_back(std::move(record));
  }
  records_cv_.notify_one();
}

// Events go to clients the moment the loop reports them; storing them is the records thread's
// work, so neither a trial's bookkeeping nor a slow or failing disk delays an e-stop event.
void App::event_thread() {
  auto drain = [this] {
    bool any = false;
    LoopEvent e;
    while (loop_->next_event(e)) {
      any = true;
      try {
        if (e.kind == LoopEvent::Kind::kTrialEnded) {
          Record r;
          r.kind = Record::Kind::kTrialEnd;
          r.end = e;
          enqueue(std::move(r));
          continue;
        }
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
            payload =
                Json{{"state", "hold"}, {"message", "tracker frames are stale: pressures held, estimators frozen"}};
            break;
          case LoopEvent::Kind::kHoldEnded:
            event["event"] = "safety";
            payload = Json{{"state", "ok"}, {"message", "tracker frames are fresh again"}};
            break;
          case LoopEvent::Kind::kPlanStep: {
            event["event"] = "plan_step";
            Json step = nullptr;
            {
              std::lock_guard lock(plan_mutex_);
              if (plan_run_.trial_id == e.trial_id && e.code >= 0 &&
                  static_cast<std::size_t>(e.code) < plan_run_.steps.size()) {
                step = plan_run_.steps[static_cast<std::size_t>(e.code)];
                plan_run_.applied = std::max(plan_run_.applied, e.code);
                // The state shows the path the loop now follows.
                if (const auto& path = plan_run_.settings[static_cast<std::size_t>(e.code)].path)
                  active_path_.store(std::make_shared<const ActivePath>(ActivePath{path.get(), path_json(*path)}));
              }
            }
            payload = Json{{"index", e.code}, {"step", std::move(step)}};
            break;
          }
        }
        if (e.trial_id >= 0) event["trial_id"] = e.trial_id;
        for (const auto& [key, value] : payload.items()) event[key] = value;
        emit(event);
        Record r;
        r.trial_id = e.trial_id >= 0 ? std::optional<std::int64_t>(e.trial_id) : std::nullopt;
        r.event_kind = event["event"].get<std::string>();
        r.payload_json = payload.dump();
        r.t_s = e.t_s;
        enqueue(std::move(r));
      } catch (const std::exception& ex) {
        std::cerr << "softarm: event: " << ex.what() << "\n";
      }
    }
    return any;
  };
  while (!stopping_) {
    const bool any = drain();
    // The loop thread's MuJoCo warnings (the hook only records them), printed here.
    hardware::report_mujoco_warnings(stderr);
    try {
      check_storage(std::chrono::steady_clock::now());
    } catch (const std::exception& ex) {
      std::cerr << "softarm: storage check: " << ex.what() << "\n";
    }
    if (!any) std::this_thread::sleep_for(5ms);
  }
  drain();
}

void App::records_thread() {
  auto backoff = 100ms;
  for (;;) {
    Record* front = nullptr;
    {
      std::unique_lock lock(records_mutex_);
      records_cv_.wait(lock, [&] { return !records_.empty() || records_stop_; });
      if (records_.empty()) return;
      front = &records_.front();  // stays valid: only this thread pops, push_back keeps references
    }
    bool done = false;
    try {
      done = write_record(*front);
    } catch (const std::exception& e) {
      std::cerr << "softarm: trial log: " << e.what() << "\n";
    }
    if (done) {
      backoff = 100ms;
      std::lock_guard lock(records_mutex_);
      records_.pop_front();
      continue;
    }
    records_failures_.fetch_add(1);
    // The database fails: trials that ended behind this record end now all the same (for the
    // API and the clients); their records wait their turn.
    std::vector<Record*> ends;
    {
      std::lock_guard lock(records_mutex_);
      for (Record& r : records_)
        if (r.kind == Record::Kind::kTrialEnd && !r.prepared) ends.push_back(&r);
    }
    for (Record* r : ends) {
      try {
        r->prepared = prepare_trial_end(r->end);
        settle_unsaved(r->end.trial_id, *r->prepared, r->end.metrics.samples);
      } catch (const std::exception& e) {
        std::cerr << "softarm: trial " << r->end.trial_id << ": " << e.what() << "\n";
      }
    }
    std::unique_lock lock(records_mutex_);
    if (records_stop_ && std::chrono::steady_clock::now() >= records_deadline_) {
      // Exiting with the database still failing: such a trial stays 'running' in the file and
      // the next start marks it 'aborted' (its committed samples kept).
      records_dropped_.fetch_add(static_cast<std::int64_t>(records_.size()));
      std::cerr << "softarm: trial log: " << records_.size() << " records could not be written before exit\n";
      records_.clear();
      return;
    }
    records_cv_.wait_for(lock, backoff, [&] { return records_stop_; });
    backoff = std::min<std::chrono::milliseconds>(backoff * 2, 2s);
  }
}

App::TrialEndRecord App::prepare_trial_end(const LoopEvent& e) {
  TrialEndRecord end;
  end.status = db_status_of(e.code);
  end.dropped = sink_->dropped_of(e.trial_id);
  end.metrics_json = metrics_json(e.metrics, end.dropped, e.sim_s, e.wall_s);
  end.ended_at = iso_now();
  {
    std::lock_guard lock(reasons_mutex_);
    const auto it = end_reasons_.find(e.trial_id);
    if (it != end_reasons_.end()) {
      end.reason = it->second;
      end_reasons_.erase(it);
    }
  }
  if (end.reason.empty()) {
    switch (static_cast<TrialOutcome>(e.code)) {
      case TrialOutcome::kEstop: end.reason = "e-stop"; break;
      case TrialOutcome::kFault: end.reason = hardware::describe(loop_->state().fault); break;
      default: break;
    }
  }
  // The writer commits what it still holds at once (at most its ring: 8 s at 1 kHz, tens of ms
  // to commit); the figure's copy is ready after its end marker. A failing or overloaded
  // database does not hold the trial's end up for longer than this.
  writer_->flush(500ms);
  if (std::optional<std::vector<std::uint8_t>> summary = summaries_->take(e.trial_id))
    end.plot_summary = std::move(*summary);
  return end;
}

void App::announce_trial_end(std::int64_t id, const TrialEndRecord& end, std::int64_t samples) {
  Json event{{"type", "event"},    {"event", "trial"},
             {"trial_id", id},     {"status", db::to_string(end.status)},
             {"samples", samples}, {"dropped_samples", end.dropped}};
  if (!end.reason.empty()) event["reason"] = end.reason;
  emit(event);
}

void App::settle_unsaved(std::int64_t id, TrialEndRecord& end, std::int64_t samples) {
  {
    std::lock_guard lock(trials_mutex_);
    unsaved_[id] = end;
    if (running_trial_ == id) running_trial_ = -1;
  }
  trial_done_.notify_all();
  if (!end.announced) {
    end.announced = true;
    announce_trial_end(id, end, samples);
  }
}

bool App::write_record(Record& record) {
  if (record.kind == Record::Kind::kEvent) {
    std::lock_guard lock(db_mutex_);
    db_->add_event(record.trial_id, record.event_kind, record.payload_json, record.t_s);
    return true;
  }
  const LoopEvent& e = record.end;
  if (!record.prepared) record.prepared = prepare_trial_end(e);
  TrialEndRecord& end = *record.prepared;
  std::string error;
  {
    // A client that sees the trial finished may start the next one and read its figure at once:
    // the copy goes in first, and the status changes in the database and here together.
    std::lock_guard lock(trials_mutex_);
    try {
      std::lock_guard db_lock(db_mutex_);
      db::Database::Transaction txn(*db_);
      if (!end.plot_summary.empty()) db_->put_trial_blob(e.trial_id, "plot_summary", end.plot_summary);
      db_->finish_trial(e.trial_id, end.status, end.metrics_json, end.dropped, end.reason);
      Json payload = Json::object();
      if (!end.reason.empty()) payload["reason"] = end.reason;
      db_->add_event(e.trial_id, std::string("trial_") + db::to_string(end.status), payload.dump(), e.t_s);
      txn.commit();
      unsaved_.erase(e.trial_id);
      if (running_trial_ == e.trial_id) running_trial_ = -1;
    } catch (const db::DbError& ex) {
      error = ex.what();
    }
  }
  if (!error.empty()) {
    std::cerr << "softarm: trial " << e.trial_id << ": its end is not stored yet (retrying): " << error << "\n";
    settle_unsaved(e.trial_id, end, e.metrics.samples);
    return false;
  }
  trial_done_.notify_all();
  if (!end.announced) {
    end.announced = true;
    announce_trial_end(e.trial_id, end, e.metrics.samples);
  }
  return true;
}

// Free space (every storage_check_period) and the writer's health (every call). A running trial
// ends as 'failed' when either goes bad; clients hear of each change of state.
void App::check_storage(std::chrono::steady_clock::time_point now) {
  if (now >= next_space_check_) {
    next_space_check_ = now + options_.storage_check_period;
    struct statvfs fs {};
    std::filesystem::path dir = std::filesystem::absolute(options_.db_path).parent_path();
    if (::statvfs(dir.c_str(), &fs) == 0) free_bytes_ = static_cast<std::uint64_t>(fs.f_bavail) * fs.f_frsize;
  }
  const db::TrialWriterStats w = writer_->stats();
  if (w.failing > 0) {
    if (!writer_failing_since_) writer_failing_since_ = now;
  } else {
    writer_failing_since_.reset();
  }
  StorageState state = StorageState::kOk;
  std::string message;
  const std::uint64_t free = free_bytes_.load();
  // A storage error (disk full, I/O) is final at once; anything else (a lock another program
  // holds) after a second of failed commits.
  if (writer_failing_since_ && (db::is_storage_error(w.last_error_code) || now - *writer_failing_since_ >= 1s)) {
    state = StorageState::kError;
    message = "the trial log cannot be written: " + writer_->last_error();
  } else if (free < options_.min_free_bytes) {
    state = StorageState::kLow;
    message = "disk space low: " + mib(free) + " free, below the " + mib(options_.min_free_bytes) + " margin";
  }
  const StorageState was = storage_state_.exchange(state);
  {
    std::lock_guard lock(storage_mutex_);
    storage_message_ = message;
  }
  if (state != StorageState::kOk) end_running_trial_failed(message);
  if (state == was) return;
  const char* name = state == StorageState::kOk ? "ok" : state == StorageState::kLow ? "low" : "error";
  Json payload{{"state", name},
               {"free_bytes", free},
               {"message", state == StorageState::kOk ? "the trial log is writable again" : message}};
  Json event{{"type", "event"}, {"event", "storage"}};
  for (const auto& [key, value] : payload.items()) event[key] = value;
  emit(event);
  Record r;
  r.event_kind = "storage";
  r.payload_json = payload.dump();
  enqueue(std::move(r));
}

void App::end_running_trial_failed(const std::string& reason) {
  const std::int64_t id = loop_->state().trial_id;
  if (id < 0) return;
  {
    std::lock_guard lock(reasons_mutex_);
    if (end_reasons_.count(id)) return;  // asked already
    end_reasons_[id] = reason;
  }
  LoopCommand c;
  c.kind = LoopCommand::Kind::kTrialStop;
  c.trial_id = id;
  c.end = static_cast<std::uint8_t>(TrialOutcome::kFailed);
  if (!loop_->send(c)) {
    std::lock_guard lock(reasons_mutex_);
    end_reasons_.erase(id);  // tried again at the next check
  }
}

Json App::storage_json() const {
  const StorageState state = storage_state_.load();
  Json out{{"state", state == StorageState::kOk    ? "ok"
                     : state == StorageState::kLow ? "low"
                                                   : "error"},
           {"free_bytes", free_bytes_.load()},
           {"min_free_bytes", options_.min_free_bytes},
           {"read_only", read_only_}};
  if (state != StorageState::kOk) {
    std::lock_guard lock(storage_mutex_);
    out["message"] = storage_message_;
  }
  return out;
}

std::optional<ApiResult> App::refuse_for_storage(std::optional<double> duration_s) const {
  if (read_only_)
    return api_error(503, "read_only",
                     "the database " + options_.db_path.string() + " is read-only: no trial can be logged");
  const StorageState state = storage_state_.load();
  if (state == StorageState::kError) {
    std::lock_guard lock(storage_mutex_);
    return api_error(503, "storage_error", storage_message_);
  }
  const std::uint64_t free = free_bytes_.load();
  if (state == StorageState::kLow || free < options_.min_free_bytes) {
    return api_error(507, "insufficient_storage",
                     "disk space low: " + mib(free) + " free, below the " + mib(options_.min_free_bytes) + " margin");
  }
  if (duration_s) {
    const double bytes = *duration_s / preset_.control_period_s * static_cast<double>(kSampleBytesEstimate);
    if (bytes > static_cast<double>(free - options_.min_free_bytes)) {
      return api_error(507, "insufficient_storage",
                       "a " + json_number(*duration_s) + " s trial needs about " +
                           mib(static_cast<std::uint64_t>(bytes)) + "; " + mib(free - options_.min_free_bytes) +
                           " are free above the " + mib(options_.min_free_bytes) + " margin",
                       Json{{"free_bytes", free}, {"needed_bytes", static_cast<std::uint64_t>(bytes)}});
    }
  }
  return std::nullopt;
}

Json App::health() {
  return Json{{"status", "ok"},
              {"version", kVersion},
              {"preset", preset_.name},
              {"plant", options_.plant},
              {"storage", storage_json()}};
}

Json App::state_json(const LoopState& state, const control::Preset& preset) {
  const control::Sample& s = state.sample;
  Json segments = Json::array();
  for (int j = 0; j < preset.fmas; ++j) {
    const control::FmaEstimate& e = s.fma[j];
    const control::FmaCommand& c = s.command[j];
    segments.push_back(Json{{"theta_rad", e.theta_rad},
                            {"phi_rad", e.phi_rad},
                            {"theta_hat_rad", e.theta_hat_rad},
                            {"phi_hat_rad", e.phi_hat_rad},
                            {"u", c.u},
                            {"delta_hat", e.delta_hat},
                            {"pressure_kpa", Json::array({c.pressure_kpa[0], c.pressure_kpa[1], c.pressure_kpa[2]})}});
  }
  Json out{{"type", "state"},
           {"seq", state.ticks},
           {"t_s", s.t_s},
           {"trial_id", state.trial_id >= 0 ? Json(state.trial_id) : Json(nullptr)},
           {"mode", control::to_string(s.mode)},
           {"estimator", control::to_string(s.estimator)},
           {"anti_windup", state.anti_windup},
           {"shaping", state.shaping},
           {"tip_m", vec_json(s.tip_m)},
           {"target_m", vec_json(s.target_m)},
           {"segments", segments},
           {"loop", Json{{"rate_hz", state.rate_hz},
                         {"overruns", state.overruns},
                         {"stamp_s", state.stamp_s},
                         {"realtime_priority", state.realtime_priority}}}};
  out["true_tip_m"] = s.has_true_tip ? vec_json(s.true_tip_m) : Json(nullptr);
  out["tracker_frame_age_s"] = state.frame_age_s;
  out["force_active"] = state.force_active;
  out["safety"] = hardware::to_string(state.safety);
  out["fault"] = state.fault == hardware::FaultCode::kNone ? Json(nullptr) : Json(hardware::to_string(state.fault));
  return out;
}

Json App::state() {
  const LoopState loop = loop_->state();
  Json out = state_json(loop, preset_);
  // "path": what the target follows, with its time ("t_s"), or null.
  out["path"] = nullptr;
  if (loop.path != nullptr) {
    const std::shared_ptr<const ActivePath> active = active_path_.load();
    if (active && active->path == loop.path) {
      Json path = active->json;
      path["t_s"] = loop.path_t_s;
      out["path"] = std::move(path);
    }
  }
  out["storage"] = storage_json();
  return out;
}

Json App::workspace() { return workspace_; }

Json App::config() {
  const auto lock = lock_settings();
  Json regulated = Json::array();
  const char* axis[3] = {"x", "y", "z"};
  for (int c = 0; c < preset_.channel_count; ++c) regulated.push_back(axis[preset_.channels[c].coordinate]);
  const control::RbfnnParams& r = rbfnn_set_ == "paper" ? preset_.rbfnn_paper : preset_.rbfnn_default;
  const control::JointLayout joint = control::joint_layout(r, preset_.channel_count);
  return Json{
      {"preset", preset_.name},
      {"description", preset_.description},
      {"plant", options_.plant},
      {"fmas", preset_.fmas},
      {"regulated", regulated},
      {"mapping", preset_.mapping == control::MappingKind::kJacobian ? "jacobian" : "decoupled"},
      {"gains", gains_to_json(gains_)},
      {"gain_names", gain_names_json()},
      {"estimator", control::to_string(estimator_)},
      {"anti_windup", anti_windup_},
      {"shaping", shaping_},
      {"rbfnn", Json{{"set", control::to_string(r.set)},
                     {"neurons", r.neurons},
                     {"width", r.width},
                     {"first_batch", r.first_batch},
                     {"batch", r.batch},
                     {"window", r.window},
                     {"normalise", r.normalise}}},
      {"rbfnn_joint", Json{{"grid", joint.grid}, {"neurons", joint.neurons}, {"width", joint.width}}},
      {"limits", Json{{"theta_min_rad", preset_.limits.theta_min_rad},
                      {"theta_max_rad", preset_.limits.theta_max_rad},
                      {"phi_min_rad", preset_.limits.phi_min_rad},
                      {"phi_max_rad", preset_.limits.phi_max_rad},
                      {"p_max_kpa", preset_.limits.p_max_kpa}}},
      {"model", Json{{"n", preset_.model.n},
                     {"k", preset_.model.k},
                     {"r", preset_.model.r},
                     {"u_unit_kpa", preset_.model.u_unit_kpa},
                     {"length_m", preset_.model.length_m}}},
      {"rest_tip_m", vec_json(control::rest_tip(preset_))},
      {"control_period_s", preset_.control_period_s},
      {"state_rate_hz", options_.state_rate_hz},
      {"time_scale", options_.time_scale},
  };
}

std::unique_lock<std::mutex> App::lock_settings() {
  std::unique_lock lock(settings_mutex_);
  std::lock_guard plan(plan_mutex_);
  while (plan_run_.synced < plan_run_.applied) {
    const PlanSettings& s = plan_run_.settings[static_cast<std::size_t>(++plan_run_.synced)];
    if (s.gains) gains_ = *s.gains;
    if (s.estimator) estimator_ = *s.estimator;
    if (s.rbfnn) rbfnn_set_ = *s.rbfnn;
  }
  return lock;
}

ApiResult App::plan_refused(const std::vector<PlanProblem>& problems) {
  return api_error(422, "invalid_plan",
                   "the plan has " + std::to_string(problems.size()) +
                       (problems.size() == 1 ? " problem: " : " problems; the first: ") +
                       plan_problems_text({problems.front()}),
                   Json{{"problems", plan_problems_json(problems)}});
}

control::StabilityReport App::report_for(const control::Gains& gains) const {
  return control::stability_report(gains, preset_.model, preset_.sigma_min, preset_.sigma_dot_max);
}

std::optional<ApiResult> App::merge_gains_locked(const GainsRequest& request, control::Gains& out) {
  for (const auto& [name, value] : request.gains) {
    // As PUT /api/gains checks them, for the dry run too.
    if (!std::isfinite(value) || !(value > 0.0))
      return api_error(422, "invalid_value", name + " must be a finite number > 0");
  }
  try {
    out = apply_gains(gains_, request.gains);
  } catch (const std::exception& e) {
    return api_error(422, "invalid_value", e.what());
  }
  return std::nullopt;
}

Json App::stability() {
  const auto lock = lock_settings();
  return stability_report_to_json(report_for(gains_));
}

ApiResult App::stability_of(const GainsRequest& proposed) {
  control::Gains gains;
  {
    const auto lock = lock_settings();
    if (std::optional<ApiResult> refused = merge_gains_locked(proposed, gains)) return *refused;
  }
  Json report = stability_report_to_json(report_for(gains));
  report["gains"] = gains_to_json(gains);
  return ApiResult{200, std::move(report)};
}

ApiResult App::put_gains(const GainsRequest& request) {
  control::Gains gains;
  control::StabilityReport report;
  {
    // Merge, send and keep under one lock: two PUTs at once cannot lose one's gains, and
    // /api/config says what the loop was told last.
    const auto lock = lock_settings();
    if (std::optional<ApiResult> refused = merge_gains_locked(request, gains)) return *refused;
    report = report_for(gains);
    if (!report.ok && !request.force) {
      return api_error(422, "unstable_gains",
                       "the gains fail the stability conditions (23); send \"force\": true to apply them anyway",
                       Json{{"report", stability_report_to_json(report)}});
    }
    LoopCommand c;
    c.kind = LoopCommand::Kind::kGains;
    c.gains = gains;
    if (!send(c)) return api_error(503, "loop_busy", "the control loop did not take the command");
    gains_ = gains;
  }
  emit(Json{{"type", "event"}, {"event", "gains"}, {"gains", gains_to_json(gains)}, {"forced", !report.ok}});
  return ApiResult{
      200,
      Json{{"gains", gains_to_json(gains)}, {"forced", !report.ok}, {"stability", stability_report_to_json(report)}}};
}

ApiResult App::put_estimator(const EstimatorRequest& request) {
  LoopCommand c;
  c.kind = LoopCommand::Kind::kEstimator;
  c.estimator = request.estimator;
  std::string set;
  bool anti_windup = true;
  bool shaping = false;
  {
    const auto lock = lock_settings();
    set = request.rbfnn.value_or(rbfnn_set_);
    // A new set starts a fresh network (its data is cleared); the same set keeps what it learnt.
    if (set != rbfnn_set_) c.rbfnn_set = control::rbfnn_set_from_string(set);
    anti_windup = request.anti_windup.value_or(anti_windup_);
    c.anti_windup = anti_windup ? 1 : 0;
    shaping = request.shaping.value_or(shaping_);
    c.shaping = shaping ? 1 : 0;
    if (!send(c)) return api_error(503, "loop_busy", "the control loop did not take the command");
    estimator_ = request.estimator;
    rbfnn_set_ = set;
    anti_windup_ = anti_windup;
    shaping_ = shaping;
  }
  Json body{{"estimator", control::to_string(request.estimator)},
            {"rbfnn", set},
            {"anti_windup", anti_windup},
            {"shaping", shaping}};
  emit(Json{{"type", "event"},
            {"event", "estimator"},
            {"estimator", body["estimator"]},
            {"rbfnn", set},
            {"anti_windup", anti_windup},
            {"shaping", shaping}});
  // A switch in the middle of a trial goes into its event log: its config holds only the
  // settings it started with.
  std::int64_t trial = -1;
  {
    std::lock_guard lock(trials_mutex_);
    trial = running_trial_;
  }
  if (trial >= 0) {
    Record r;
    r.trial_id = trial;
    r.event_kind = "estimator";
    r.payload_json = body.dump();
    r.t_s = loop_->state().sample.t_s;
    enqueue(std::move(r));
  }
  return ApiResult{200, std::move(body)};
}

std::optional<ApiResult> App::build_path(const PathRequest& request, const control::Vec3& default_center_m,
                                         std::shared_ptr<const control::Path>& out) const {
  try {
    out = std::make_shared<const control::Path>(checked_path(preset_, make_path(request, default_center_m)));
  } catch (const UnreachablePath& e) {
    return api_error(
        422, "unreachable", e.what(),
        Json{{"t_s", e.t_s}, {"position_m", vec_json(e.position_m)}, {"nearest_m", vec_json(e.nearest_m)}});
  } catch (const std::invalid_argument& e) {
    return api_error(422, "invalid_value", std::string("path: ") + e.what(), Json{{"field", "path"}});
  }
  return std::nullopt;
}

bool App::send_target(LoopCommand command, std::shared_ptr<const control::Path> path) {
  std::lock_guard lock(paths_mutex_);
  command.kind = LoopCommand::Kind::kTarget;
  command.path = path.get();
  if (path) {
    paths_.push_back(path);
    active_path_.store(std::make_shared<const ActivePath>(ActivePath{path.get(), path_json(*path)}));
  }
  if (paths_.empty()) return send(command);
  // The loop follows at most this command's path once it has applied it.
  if (!loop_->send_and_wait(command, 1s)) return false;
  std::erase_if(paths_, [&](const auto& p) { return p != path; });
  return true;
}

ApiResult App::post_target(const TargetRequest& request) {
  if (request.path) {
    const LoopState now = loop_->state();
    // The loop starts no path while vented (ControlLoop::apply): say so rather than accept it.
    if (now.sample.mode == control::Mode::kEstop || now.sample.mode == control::Mode::kFault)
      return api_error(409, "estop", "the robot is stopped (e-stop or fault): reset it before starting a path");
    std::shared_ptr<const control::Path> path;
    if (std::optional<ApiResult> refused = build_path(*request.path, now.sample.target_m, path)) return *refused;
    if (!send_target(LoopCommand{}, path))
      return api_error(503, "loop_busy", "the control loop did not take the command");
    return ApiResult{200, Json{{"path", path_json(*path)}, {"target_m", vec_json(path->at(0.0))}}};
  }
  CheckedTarget target;
  if (std::optional<ApiResult> refused = check_api_target(preset_, request.target_m, target)) return *refused;
  LoopCommand c;
  c.vec = target.target_m;
  c.joints = target.joints;
  c.has_joints = true;
  if (!send_target(c, nullptr)) return api_error(503, "loop_busy", "the control loop did not take the command");
  Json body{{"target_m", vec_json(target.target_m)}};
  if (target.adjusted) {
    // Within the tolerance of the workspace: regulated to the nearest reachable point.
    body["adjusted"] = true;
    body["requested_m"] = vec_json(target.requested_m);
    body["adjusted_m"] = target.adjusted_m;
  }
  return ApiResult{200, std::move(body)};
}

ApiResult App::post_trial(const TrialRequest& request) {
  std::optional<CheckedTarget> target;
  if (request.target_m) {
    if (std::optional<ApiResult> refused = check_api_target(preset_, *request.target_m, target.emplace()))
      return *refused;
  }
  std::optional<Plan> plan;
  std::vector<PlanProblem> shape_problems;  // reported with the complete check's, all at once
  if (request.plan) {
    ParsedPlan parsed = parse_plan(*request.plan);
    if (!parsed.problems.empty() && !control::find_preset(parsed.plan.preset)) return plan_refused(parsed.problems);
    plan = std::move(parsed.plan);
    shape_problems = std::move(parsed.problems);
  }
  const std::optional<double> duration_s = plan ? std::optional<double>(plan->duration_s) : request.duration_s;
  std::shared_ptr<const control::Path> path;
  if (request.path) {
    if (target && request.path->kind == control::PathKind::kWaypoints)
      return api_error(400, "bad_request", "a waypoints path gives its own points: leave out \"target_m\"");
    // Centred on target_m, else on the rest pose if the trial starts from rest, else on the
    // current target.
    const control::Vec3 center = target                                     ? target->target_m
                                 : request.reset && options_.plant == "sim" ? control::rest_tip(preset_)
                                                                            : loop_->state().sample.target_m;
    if (std::optional<ApiResult> refused = build_path(*request.path, center, path)) return *refused;
  }
  const LoopState now = loop_->state();
  if (now.sample.mode == control::Mode::kEstop || now.sample.mode == control::Mode::kFault)
    return api_error(409, "estop", "the robot is stopped (e-stop or fault); reset it first");
  std::lock_guard lock(trials_mutex_);
  if (running_trial_ >= 0)
    return api_error(409, "trial_running", "trial " + std::to_string(running_trial_) + " is running",
                     Json{{"trial_id", running_trial_}});
  if (std::optional<ApiResult> refused = refuse_for_storage(duration_s)) return *refused;
  // The settings the loop runs the trial with, recorded as they are sent: nothing changes them
  // in between.
  const auto settings = lock_settings();
  control::EstimatorKind estimator = request.estimator;
  CompiledPlan compiled;
  if (plan) {
    estimator = apply_estimator_override(
        *plan, request.estimator_given ? std::optional<control::EstimatorKind>(request.estimator) : std::nullopt,
        estimator_);
    compiled = compile_plan(*plan, PlanContext{&preset_, gains_, estimator, options_.plant == "sim"});
    const std::vector<PlanProblem> problems = merge_problems(std::move(shape_problems), compiled.problems);
    if (!problems.empty()) return plan_refused(problems);
  }
  Json config{{"gains", gains_to_json(gains_)},
              {"estimator", control::to_string(estimator)},
              {"rbfnn", rbfnn_set_},
              {"anti_windup", anti_windup_},
              {"shaping", shaping_},
              {"reset", request.reset},
              {"time_scale", options_.time_scale}};
  if (target) config["target_m"] = vec_json(target->target_m);
  if (target && target->adjusted) config["requested_m"] = vec_json(target->requested_m);
  if (path) config["path"] = path_json(*path);
  if (duration_s) config["duration_s"] = *duration_s;
  if (plan) config["plan"] = plan->json;
  db::TrialInfo info;
  info.name = request.name;
  info.preset = preset_.name;
  info.plant = options_.plant;
  info.estimator = estimator;
  info.fmas = preset_.fmas;
  info.true_tip = options_.plant == "sim";  // only the simulated plant knows its true tip (SPEC §6)
  info.config_json = config.dump();
  std::int64_t id = 0;
  try {
    std::lock_guard db_lock(db_mutex_);
    id = db_->create_trial(info);
  } catch (const db::DbError& e) {
    return api_error(503, "storage_error", std::string("the trial could not be recorded: ") + e.what());
  }
  LoopCommand c;
  c.kind = LoopCommand::Kind::kTrialStart;
  c.trial_id = id;
  c.estimator = estimator;
  c.reset = request.reset;
  c.duration_s = duration_s.value_or(0.0);
  if (target && !path) {
    c.vec = target->target_m;
    c.joints = target->joints;
    c.has_joints = true;
  }
  std::unique_lock paths_lock(paths_mutex_);
  if (path) {
    c.path = path.get();
    paths_.push_back(path);  // until a later kTarget command replaces it
    active_path_.store(std::make_shared<const ActivePath>(ActivePath{path.get(), path_json(*path)}));
  }
  if (plan) {
    // Its events name their steps from the first tick on. The plan's paths live as long as the
    // plan's record (a target the API sets meanwhile must not free them); the last plan's go to
    // paths_, where they stay until the loop has applied a later target.
    std::lock_guard plan_lock(plan_mutex_);
    paths_.insert(paths_.end(), plan_run_.paths.begin(), plan_run_.paths.end());
    plan_run_ = PlanRun{};
    plan_run_.trial_id = id;
    for (const PlanStep& step : plan->steps) plan_run_.steps.push_back(step.json);
    plan_run_.settings = compiled.settings;
    plan_run_.paths = compiled.paths;
  }
  // The plan's commands go first: the loop keeps them for this trial and starts applying them at
  // the trial's first tick, by its own sample count (exact to the tick, no timing on this side).
  bool sent = true;
  for (LoopCommand& step : compiled.schedule) {
    step.trial_id = id;
    if (!(sent = send(step))) break;
  }
  sent = sent && loop_->send(c);
  paths_lock.unlock();
  if (!sent) {
    // It never started: no row may stay 'running' for it.
    try {
      std::lock_guard db_lock(db_mutex_);
      db_->delete_trial(id);
    } catch (const db::DbError& e) {
      std::cerr << "softarm: trial " << id << " the loop refused could not be removed: " << e.what() << "\n";
    }
    return api_error(503, "loop_busy", "the control loop did not take the command");
  }
  running_trial_ = id;
  const bool switched = estimator_ != estimator;
  estimator_ = estimator;
  Json started{{"type", "event"}, {"event", "trial"}, {"trial_id", id}, {"status", "running"}, {"name", request.name}};
  if (plan) started["plan"] = plan->json;
  emit(started);
  if (switched)  // a trial may switch the estimator: clients hear of it as of any other switch
    emit(Json{{"type", "event"},
              {"event", "estimator"},
              {"estimator", control::to_string(estimator_)},
              {"rbfnn", rbfnn_set_},
              {"anti_windup", anti_windup_},
              {"shaping", shaping_}});
  return ApiResult{201, Json{{"id", id}}};
}

Json App::trial_json(const db::TrialRecord& trial) {
  Json out = Json::parse(db::to_json(trial));
  return out;
}

void App::overlay_unsaved(Json& trial) const {
  const auto id = trial["id"].get<std::int64_t>();
  std::lock_guard lock(trials_mutex_);
  const auto it = unsaved_.find(id);
  if (it == unsaved_.end()) return;
  const TrialEndRecord& end = it->second;
  trial["status"] = db::to_string(end.status);
  trial["ended_at"] = end.ended_at;
  trial["metrics"] = Json::parse(end.metrics_json);
  trial["dropped_samples"] = end.dropped;
  trial["end_reason"] = end.reason.empty() ? Json(nullptr) : Json(end.reason);
  trial["stored"] = false;  // this end is not in the database yet (it is retried)
}

ApiResult App::stop_trial(std::int64_t id) {
  std::optional<db::TrialRecord> trial;
  {
    std::lock_guard lock(db_mutex_);
    trial = db_->get_trial(id);
  }
  if (!trial) return api_error(404, "not_found", "no trial " + std::to_string(id));
  {
    std::unique_lock lock(trials_mutex_);
    if (running_trial_ != id) return api_error(409, "not_running", "trial " + std::to_string(id) + " is not running");
    LoopCommand c;
    c.kind = LoopCommand::Kind::kTrialStop;
    c.trial_id = id;
    if (!loop_->send(c)) return api_error(503, "loop_busy", "the control loop did not take the command");
    // The metrics come with the loop's end of the trial; the wait is for the writer's last
    // batch and the record (or, on a failing disk, the first attempt at it).
    if (!trial_done_.wait_for(lock, 10s, [&] { return running_trial_ != id; }))
      return api_error(504, "timeout", "the trial did not end in time");
  }
  return get_trial(id);
}

ApiResult App::list_trials(const TrialPage& page) {
  std::vector<db::TrialRecord> trials;
  std::int64_t total = 0;
  {
    std::lock_guard lock(db_mutex_);
    trials = db_->list_trials(std::clamp(page.limit, 1, TrialPage::kMaxLimit), page.before);
    total = db_->trial_count();
  }
  Json out = Json::array();
  for (const db::TrialRecord& t : trials) {
    Json trial = trial_json(t);
    overlay_unsaved(trial);
    out.push_back(std::move(trial));
  }
  // Older trials exist below the oldest of this page when the page is full.
  Json next = trials.size() == static_cast<std::size_t>(page.limit) && trials.front().id > 1 ? Json(trials.front().id)
                                                                                             : Json(nullptr);
  if (!next.is_null()) {
    std::lock_guard lock(db_mutex_);
    if (db_->list_trials(1, trials.front().id).empty()) next = nullptr;
  }
  return ApiResult{200, Json{{"trials", out}, {"total", total}, {"next_before", next}}};
}

ApiResult App::get_trial(std::int64_t id) {
  Json out;
  {
    std::lock_guard lock(db_mutex_);
    const std::optional<db::TrialRecord> trial = db_->get_trial(id);
    if (!trial) return api_error(404, "not_found", "no trial " + std::to_string(id));
    out = trial_json(*trial);
    // Counted once by the writer at the trial's end; rows are counted only until then (a scan).
    out["samples"] = trial->stored_samples ? *trial->stored_samples : db_->sample_count(id);
    // A plan's steps as the loop applied them: where the dashboard marks them on the trial's plots.
    Json steps = Json::array();
    for (const db::EventRecord& e : db_->list_events(id)) {
      if (e.kind != "plan_step") continue;
      Json step = Json::parse(e.payload_json, nullptr, false);
      if (step.is_discarded() || !step.is_object()) continue;
      step["t_s"] = e.t_s ? Json(*e.t_s) : Json(nullptr);
      steps.push_back(std::move(step));
    }
    if (!steps.empty()) out["plan_steps"] = std::move(steps);
  }
  overlay_unsaved(out);
  return ApiResult{200, out};
}

ApiResult App::delete_trial(std::int64_t id) {
  std::lock_guard lock(trials_mutex_);
  if (running_trial_ == id) return api_error(409, "trial_running", "stop trial " + std::to_string(id) + " first");
  if (unsaved_.count(id))
    return api_error(409, "not_stored", "trial " + std::to_string(id) + "'s end is not stored yet");
  std::lock_guard db_lock(db_mutex_);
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
  PrometheusText out;
  out.family("softarm_loop_period_seconds", "histogram", "Measured control loop period (sim time).");
  std::int64_t cumulative = 0;
  for (int b = 0; b < kPeriodBuckets - 1; ++b) {
    cumulative += s.period_histogram[b];
    out.sample("softarm_loop_period_seconds_bucket", cumulative,
               "le=\"" + PrometheusText::number(kPeriodBucketEdges_s[static_cast<std::size_t>(b)]) + "\"");
  }
  cumulative += s.period_histogram[kPeriodBuckets - 1];
  out.sample("softarm_loop_period_seconds_bucket", cumulative, "le=\"+Inf\"")
      .sample("softarm_loop_period_seconds_sum", s.period_sum_s)
      .sample("softarm_loop_period_seconds_count", cumulative);
  out.metric("softarm_loop_overruns_total", "counter", "Control cycles missed and skipped.", s.overruns)
      .metric("softarm_loop_ticks_total", "counter", "Control cycles run.", s.ticks)
      .metric("softarm_loop_events_dropped_total", "counter", "Loop events the full event ring could not take.",
              s.events_dropped)
      .metric("softarm_db_queue_depth", "gauge", "Samples waiting for the DB writer.", w.queue_depth)
      .metric("softarm_db_samples_written_total", "counter", "Samples committed.", w.written)
      .metric("softarm_db_samples_dropped_total", "counter", "Samples the writer could not keep.", w.dropped)
      .metric("softarm_safety_state", "gauge", "Safety layer: 0 ok, 1 hold (stale tracker), 2 fault.",
              static_cast<int>(s.safety))
      .metric("softarm_db_write_failing", "gauge", "Failed writer transactions since its last commit (0: healthy).",
              w.failing)
      .metric("softarm_db_free_bytes", "gauge", "Free space of the database's file system.", free_bytes_.load())
      .metric("softarm_storage_state", "gauge", "Trial log storage: 0 ok, 1 low on space, 2 failing.",
              static_cast<int>(storage_state_.load()))
      .metric("softarm_log_records_dropped_total", "counter", "Events that could not be stored in the trial log.",
              records_dropped_.load())
      .metric("softarm_log_record_failures_total", "counter", "Failed attempts to store a trial log record (retried).",
              records_failures_.load());
  if (hardware_ != nullptr) {
    // The drivers' own counters (all monotonic) and health, by device.
    struct Device {
      const char* label;
      const hardware::DeviceCounters& c;
      hardware::DeviceHealth health;
    };
    const Device devices[] = {{"device=\"tracker\"", hardware_->tracker().counters(), hardware_->tracker().health()},
                              {"device=\"pressure\"", hardware_->output().counters(), hardware_->output().health()}};
    struct Counter {
      const char* name;
      const char* help;
      std::atomic<std::uint64_t> hardware::DeviceCounters::*member;
    };
    using C = hardware::DeviceCounters;
    const Counter counters[] = {
        {"softarm_device_frames_total", "Frames or replies the device delivered.", &C::frames},
        {"softarm_device_crc_errors_total", "Replies with a bad CRC.", &C::crc_errors},
        {"softarm_device_timeouts_total", "Requests the device did not answer in time.", &C::timeouts},
        {"softarm_device_retries_total", "Requests sent again.", &C::retries},
        {"softarm_device_device_errors_total", "Errors the device reported.", &C::device_errors},
        {"softarm_device_reconnects_total", "Links opened again after a loss.", &C::reconnects},
        {"softarm_device_skipped_total", "Commands replaced by a newer one before they were sent.", &C::skipped}};
    for (const Counter& counter : counters) {
      out.family(counter.name, "counter", counter.help);
      for (const Device& d : devices) out.sample(counter.name, (d.c.*counter.member).load(), d.label);
    }
    out.family("softarm_device_ok", "gauge", "1 while the device driver reports ok.");
    for (const Device& d : devices) {
      out.sample("softarm_device_ok", d.health == hardware::DeviceHealth::kOk ? 1 : 0,
                 std::string(d.label) + ",health=\"" + hardware::to_string(d.health) + "\"");
    }
  }
  return out.take();
}

ApiResult App::export_samples(std::int64_t id, std::string_view format,
                              const std::function<bool(std::string_view chunk)>& sink) {
  if (format != "csv" && format != "json" && format != "mcap")
    return api_error(404, "not_found", "samples come as .csv, .json or trial.mcap");
  // A connection of its own: a long download never holds up the API's database.
  db::Database reader(options_.db_path, db::DatabaseOptions::second_connection());
  if (!reader.get_trial(id)) return api_error(404, "not_found", "no trial " + std::to_string(id));
  // MCAP hands the sink whole compressed chunks itself; a DB error throws as for the others.
  if (format == "mcap") {
    if (!export_trial_mcap(reader, id, sink)) return api_error(404, "not_found", "no trial " + std::to_string(id));
    return ApiResult{200, Json::object()};
  }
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

ApiResult App::plot_png(std::int64_t id, const std::map<std::string, std::string>& query, std::string& png) {
  PlotOptions options;
  std::vector<std::int64_t> ids{id};
  try {
    for (const auto& [key, value] : query) {
      if (key == "signals") {
        options.signals = parse_plot_signals(value);
        continue;
      }
      if (key == "token") continue;
      if (key != "width" && key != "height" && key != "compare")
        return api_error(400, "bad_request", "unknown query parameter '" + key + "'");
      // Digits only: "800px", "1e3", "0x10" or "+800" are refused, not read as far as they parse.
      const std::optional<long long> number = strict_integer(value);
      if (!number || *number > std::numeric_limits<int>::max())
        return api_error(422, "invalid_value", "plot: " + key + " must be a whole number, not '" + value + "'");
      if (key == "width")
        options.width_px = static_cast<int>(*number);
      else if (key == "height")
        options.height_px = static_cast<int>(*number);
      else
        ids.push_back(*number);
    }
    validate(options);
  } catch (const std::exception& e) {
    return api_error(422, "invalid_value", std::string("plot: ") + e.what());
  }
  db::Database reader(options_.db_path, db::DatabaseOptions::second_connection());
  try {
    const PlotFigure figure = render_stored_trials(reader, ids, {}, options, preset_);
    png.assign(figure.png.begin(), figure.png.end());
  } catch (const StoredTrialError& e) {
    if (e.kind() == StoredTrialError::Kind::kNotFound) return api_error(404, "not_found", e.what());
    return api_error(409, "no_samples", e.what());
  } catch (const std::invalid_argument& e) {
    return api_error(422, "invalid_value", std::string("plot: ") + e.what());
  }
  return ApiResult{200, Json::object()};
}

ApiResult App::post_tune(const TuneRequest& request) {
  TuneSettings settings;
  settings.sweep.preset = preset_;  // a copy: the tune builds its own simulated plants from it
  settings.jobs = 0;
  {
    const auto lock = lock_settings();
    settings.sweep.preset.gains = gains_;
    settings.sweep.preset.anti_windup = anti_windup_;
    settings.estimator = request.estimator.value_or(estimator_);
  }
  settings.estimator_label = control::to_string(settings.estimator);
  settings.budget_runs = request.budget_runs.value_or(kDefaultTuneBudgetRuns);
  const control::Preset& preset = settings.sweep.preset;
  if (request.plan) {
    ParsedPlan parsed = parse_plan(*request.plan);
    if (!parsed.problems.empty() && !control::find_preset(parsed.plan.preset)) return plan_refused(parsed.problems);
    settings.estimator = apply_estimator_override(parsed.plan, request.estimator, settings.estimator);
    settings.estimator_label = control::to_string(settings.estimator);
    // Force steps are the simulated copy's to take, whatever plant the server runs.
    CompiledPlan compiled = compile_plan(parsed.plan, PlanContext{&preset, preset.gains, settings.estimator, true});
    const std::vector<PlanProblem> problems = merge_problems(std::move(parsed.problems), compiled.problems);
    if (!problems.empty()) return plan_refused(problems);
    settings.plan = std::make_shared<const CompiledPlan>(std::move(compiled));
  } else {
    std::vector<control::Vec3> targets = request.targets_m.empty() ? default_tune_targets(preset) : request.targets_m;
    for (std::size_t i = 0; i < targets.size(); ++i) {
      CheckedTarget checked;
      if (std::optional<ApiResult> refused =
              check_api_target(preset, targets[i], checked,
                               "targets_m[" + std::to_string(i) + "]: ", Json{{"field", "targets_m"}, {"index", i}}))
        return *refused;
      targets[i] = checked.target_m;
    }
    settings.targets = std::move(targets);
    settings.sweep.duration_s = request.duration_s.value_or(default_tune_duration_s(preset));
  }
  const std::size_t per = settings.plan ? 1 : settings.targets.size();
  if (static_cast<std::size_t>(settings.budget_runs) < per)
    return api_error(422, "invalid_value", "\"budget\" must cover the scenario once (" + std::to_string(per) + " runs)",
                     Json{{"field", "budget"}});
  return tune_->start(std::move(settings));
}

ApiResult App::get_tune() { return ApiResult{200, tune_->status()}; }

ApiResult App::delete_tune() { return tune_->cancel(); }

}  // namespace softarm::server
