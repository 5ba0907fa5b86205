// The running controller behind the API: the control loop on a plant, the trial log, the
// checks a request must pass (reachability, stability) and the events. Implements Api.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <filesystem>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <thread>
#include <vector>

#include "control/params.hpp"
#include "control/path.hpp"
#include "control/stability.hpp"
#include "db/database.hpp"
#include "db/lock_file.hpp"
#include "db/writer.hpp"
#include "hardware/hardware_plant.hpp"
#include "server/api.hpp"
#include "server/control_loop.hpp"
#include "server/plan.hpp"
#include "server/plot.hpp"
#include "server/trial_figure.hpp"
#include "server/tune_job.hpp"

namespace softarm::server {

struct AppOptions {
  std::string preset = "fma-2";
  std::string plant = "sim";  // "sim" | "hardware"
  std::filesystem::path db_path = "softarm.db";
  double time_scale = 1.0;
  int state_rate_hz = 50;
  std::filesystem::path config_path;  // lab.json (plant "hardware")
  // Trials at least this long keep a decimated copy for plot.png (kPlotSummaryColumns bins or
  // more), made as the writer commits their samples, so their figure needs no read of them.
  std::int64_t plot_summary_min_samples = 100000;
  // Free space (bytes) the database's file system must keep: a trial is refused below it (or if
  // its duration would take it below), and a running one ends as 'failed' when it falls below.
  std::uint64_t min_free_bytes = 64ull << 20;
  std::chrono::milliseconds storage_check_period{1000};  // how often free space is read
  std::optional<bool> shaping{};                         // --shaping on|off; unset: the preset's
};

// Bytes a logged sample takes in the database, about (measured: ~304 for fma-2); what a trial's
// duration is checked against the free space with.
inline constexpr std::uint64_t kSampleBytesEstimate = 320;

class App final : public Api {
 public:
  // Not real-time: opens the database (recovering crashed trials), builds the plant and the
  // loop, starts them. Throws std::invalid_argument / db::DbError / std::runtime_error.
  explicit App(const AppOptions& options);
  ~App() override;

  Json health() override;
  Json state() override;
  Json config() override;
  Json stability() override;
  ApiResult stability_of(const GainsRequest& proposed) override;
  Json workspace() override;
  ApiResult put_gains(const GainsRequest& request) override;
  ApiResult put_estimator(const EstimatorRequest& request) override;
  ApiResult post_target(const TargetRequest& request) override;
  ApiResult post_trial(const TrialRequest& request) override;
  ApiResult stop_trial(std::int64_t id) override;
  ApiResult list_trials(const TrialPage& page) override;
  ApiResult get_trial(std::int64_t id) override;
  ApiResult delete_trial(std::int64_t id) override;
  ApiResult post_disturbance(const DisturbanceRequest& request) override;
  ApiResult post_estop() override;
  ApiResult post_estop_reset() override;
  std::string metrics_text() override;
  ApiResult export_samples(std::int64_t id, std::string_view format,
                           const std::function<bool(std::string_view chunk)>& sink) override;
  ApiResult plot_png(std::int64_t id, const std::map<std::string, std::string>& query, std::string& png) override;
  void on_event(std::function<void(const Json& event)> callback) override;
  std::optional<control::ChainModel> chain_model() override { return control::chain_model(preset_); }
  // A tune on a simulated copy of the preset around the gains in force (TuneJob).
  ApiResult post_tune(const TuneRequest& request) override;
  ApiResult get_tune() override;
  ApiResult delete_tune() override;

  LoopState loop_state() { return loop_->state(); }

  // The state message as published to WebSocket clients (SPEC §5).
  static Json state_json(const LoopState& state, const control::Preset& preset);
  // (The transport appends its own /metrics lines: connections, clients, dropped frames, lease.)

  // Ends a running trial as 'stopped' (metrics, dropped count) and waits until it is stored,
  // then writes what is still queued for the log; what a clean exit (SIGTERM, SIGINT) does before
  // the transport and the loop stop. At most `timeout` in all; idempotent. The destructor calls it.
  void shutdown(std::chrono::milliseconds timeout = std::chrono::seconds(10));

 private:
  class Sink;
  class Summaries;
  // What a trial's end stores, kept here until the database takes it.
  struct TrialEndRecord {
    db::TrialStatus status = db::TrialStatus::kStopped;
    std::string metrics_json;
    std::int64_t dropped = 0;
    std::string reason;    // empty: nothing more than the status
    std::string ended_at;  // ISO-8601 UTC, when the loop ended it
    std::vector<std::uint8_t> plot_summary;
    bool announced = false;  // the trial event went out
  };
  // A write for the trial log, done in order by the records thread and retried while the
  // database fails.
  struct Record {
    enum class Kind : std::uint8_t { kEvent, kTrialEnd };
    Kind kind = Kind::kEvent;
    std::optional<std::int64_t> trial_id;  // kEvent
    std::string event_kind;
    std::string payload_json = "{}";
    double t_s = 0.0;
    LoopEvent end{};                         // kTrialEnd: the loop's trial-ended event
    std::optional<TrialEndRecord> prepared;  // kTrialEnd: made once, then stored (retried)
  };
  enum class StorageState : std::uint8_t { kOk, kLow, kError };

  void event_thread();
  void records_thread();
  void enqueue(Record record);
  // One attempt; false if the database failed (the record is kept and retried).
  bool write_record(Record& record);
  TrialEndRecord prepare_trial_end(const LoopEvent& e);
  // A trial end the database has not taken: ended all the same for the API and the clients.
  void settle_unsaved(std::int64_t id, TrialEndRecord& end, std::int64_t samples);
  void announce_trial_end(std::int64_t id, const TrialEndRecord& end, std::int64_t samples);
  void check_storage(std::chrono::steady_clock::time_point now);
  void end_running_trial_failed(const std::string& reason);
  void emit(const Json& event);
  Json trial_json(const db::TrialRecord& trial);
  // The trial as stored, or with the end the database has not taken yet.
  void overlay_unsaved(Json& trial) const;
  bool send(const LoopCommand& command);
  // A kTarget command with or without a path (paths_mutex_ held by none): waits until the loop
  // has applied it, then lets go of the paths it no longer uses.
  bool send_target(LoopCommand command, std::shared_ptr<const control::Path> path);
  // The path a request asks for, centred on default_center_m unless it says otherwise, checked
  // (checked_path); or the 422 that refuses it.
  std::optional<ApiResult> build_path(const PathRequest& request, const control::Vec3& default_center_m,
                                      std::shared_ptr<const control::Path>& out) const;
  control::StabilityReport report_for(const control::Gains& gains) const;
  // The current gains with the request's applied (into out), or the 422 that refuses them;
  // settings_mutex_ held by the caller.
  std::optional<ApiResult> merge_gains_locked(const GainsRequest& request, control::Gains& out);
  // settings_mutex_, locked, with the settings the running plan's applied steps left in force.
  std::unique_lock<std::mutex> lock_settings();
  // 422 with every problem of the plan (its shape, or its check against this server).
  static ApiResult plan_refused(const std::vector<PlanProblem>& problems);
  Json storage_json() const;
  // 507 / 503 if the database cannot take a trial of this length now; nullopt if it can.
  std::optional<ApiResult> refuse_for_storage(std::optional<double> duration_s) const;

  // Lock order: trials_mutex_, then settings_mutex_, then db_mutex_. The leaves
  // (listeners_mutex_, records_mutex_, storage_mutex_, reasons_mutex_, plan_mutex_) are taken alone
  // (plan_mutex_ also last under settings_mutex_). The event
  // thread takes none but the leaves: events never wait for trial bookkeeping or the database.
  AppOptions options_;
  control::Preset preset_;
  Json workspace_;  // constant: computed once at start
  // Paths the loop may be following (LoopCommand::path points into them): kept until the loop
  // has applied a later kTarget command, which replaces whatever path it had. paths_mutex_ also
  // serialises the sends that carry or replace a path; taken after settings_mutex_.
  std::mutex paths_mutex_;
  std::vector<std::shared_ptr<const control::Path>> paths_;
  // The newest path sent and its JSON, for the state message (which shows it while the loop's
  // state says it follows this path).
  struct ActivePath {
    const control::Path* path = nullptr;
    Json json;
  };
  std::atomic<std::shared_ptr<const ActivePath>> active_path_;
  std::unique_ptr<db::DatabaseLock> lock_;  // before the database opens: one server per file
  std::unique_ptr<db::Database> db_;        // API reads and trial records; guarded by db_mutex_
  std::mutex db_mutex_;
  bool read_only_ = false;
  std::unique_ptr<Summaries> summaries_;  // the writer's observer
  std::unique_ptr<db::TrialWriter> writer_;
  std::unique_ptr<Sink> sink_;
  std::unique_ptr<ControlLoop> loop_;
  hardware::HardwarePlant* hardware_ = nullptr;  // the loop's plant on --plant hardware (metrics)

  mutable std::mutex trials_mutex_;  // trial bookkeeping below
  std::condition_variable trial_done_;
  std::int64_t running_trial_ = -1;
  std::map<std::int64_t, TrialEndRecord> unsaved_;  // ended trials the database has not taken

  mutable std::mutex settings_mutex_;  // what the loop was last told
  control::Gains gains_;
  control::EstimatorKind estimator_ = control::EstimatorKind::kIntegral;
  std::string rbfnn_set_ = "default";
  bool anti_windup_ = true;  // the preset's, then as PUT /api/estimator sets it
  bool shaping_ = false;     // the preset's (or --shaping), then as PUT /api/estimator sets it

  // The latest plan trial: its steps as written and what each leaves in force. A leaf, taken
  // after settings_mutex_: the event thread notes the steps the loop applied, lock_settings()
  // brings gains_, estimator_, rbfnn_set_ up to date with them.
  struct PlanRun {
    std::int64_t trial_id = -1;
    std::vector<Json> steps;
    std::vector<PlanSettings> settings;
    std::vector<std::shared_ptr<const control::Path>> paths;  // the schedule points into them
    int applied = -1;                                         // the last step the loop applied
    int synced = -1;                                          // the last step the settings above include
  };
  std::mutex plan_mutex_;
  PlanRun plan_run_;

  std::mutex listeners_mutex_;  // listeners_ only
  std::vector<std::function<void(const Json&)>> listeners_;

  std::mutex records_mutex_;
  std::condition_variable records_cv_;
  std::deque<Record> records_;
  bool records_stop_ = false;
  std::chrono::steady_clock::time_point records_deadline_{};
  std::atomic<std::int64_t> records_dropped_{0};   // events not logged (queue full or given up)
  std::atomic<std::int64_t> records_failures_{0};  // failed attempts to write a record

  mutable std::mutex storage_mutex_;  // storage_message_
  std::atomic<StorageState> storage_state_{StorageState::kOk};
  std::atomic<std::uint64_t> free_bytes_{0};
  std::string storage_message_;
  std::chrono::steady_clock::time_point next_space_check_{};
  std::optional<std::chrono::steady_clock::time_point> writer_failing_since_;

  std::mutex reasons_mutex_;                         // end_reasons_ only
  std::map<std::int64_t, std::string> end_reasons_;  // why the server asked a trial to end

  std::mutex shutdown_mutex_;
  bool shut_down_ = false;
  std::atomic<bool> stopping_{false};
  std::thread events_;
  std::thread records_writer_;
  std::unique_ptr<TuneJob> tune_;  // last: stopped first (shutdown), it only reads preset_ copies
};

}  // namespace softarm::server
