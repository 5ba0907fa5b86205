// The running controller behind the API: the control loop on a plant, the trial log, the
// checks a request must pass (reachability, stability) and the events. Implements Api.
#pragma once

#include <chrono>
#include <condition_variable>
#include <filesystem>
#include <memory>
#include <mutex>
#include <optional>
#include <thread>
#include <vector>

#include "control/params.hpp"
#include "control/stability.hpp"
#include "db/database.hpp"
#include "db/writer.hpp"
#include "server/api.hpp"
#include "hardware/hardware_plant.hpp"
#include "server/control_loop.hpp"
#include "server/plot.hpp"

namespace softarm::server {

struct AppOptions {
  std::string preset = "fma-2";
  std::string plant = "sim";               // "sim" | "hardware"
  std::filesystem::path db_path = "softarm.db";
  double time_scale = 1.0;
  int state_rate_hz = 50;
  std::filesystem::path config_path;       // lab.json (plant "hardware")
  // Trials at least this long keep a decimated copy for plot.png (kPlotSummaryColumns bins),
  // made in the pass that computes their metrics, so their figure needs no read of the samples.
  std::int64_t plot_summary_min_samples = 100000;
};

inline constexpr int kPlotSummaryColumns = 2000;  // figures up to this width use the summary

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
  ApiResult plot_png(std::int64_t id, const std::map<std::string, std::string>& query,
                     std::string& png) override;
  void on_event(std::function<void(const Json& event)> callback) override;

  LoopState loop_state() { return loop_->state(); }

  // The state message as published to WebSocket clients (SPEC §5).
  static Json state_json(const LoopState& state, const control::Preset& preset);
  // (The transport appends its own /metrics lines: connections, clients, dropped frames, lease.)


 private:
  class Sink;
  void event_thread();
  void finish_trial(const LoopEvent& event);
  void emit(const Json& event);
  Json trial_json(const db::TrialRecord& trial);
  TrialInfo plot_trial_info(const db::TrialRecord& trial, std::int64_t id) const;
  bool send(const LoopCommand& command);
  control::StabilityReport report_for(const control::Gains& gains) const;
  // The current gains with the request's applied (into out), or the 422 that refuses them.
  std::optional<ApiResult> merge_gains(const GainsRequest& request, control::Gains& out);

  AppOptions options_;
  control::Preset preset_;
  Json workspace_;                       // constant: computed once at start
  std::unique_ptr<db::Database> db_;     // API reads and trial records; guarded by db_mutex_
  std::mutex db_mutex_;
  std::unique_ptr<db::TrialWriter> writer_;
  std::unique_ptr<Sink> sink_;
  std::unique_ptr<ControlLoop> loop_;
  hardware::HardwarePlant* hardware_ = nullptr;  // the loop's plant on --plant hardware (metrics)

  std::mutex mutex_;                     // settings and trial bookkeeping below
  std::condition_variable trial_done_;
  control::Gains gains_;
  control::EstimatorKind estimator_ = control::EstimatorKind::kIntegral;
  std::string rbfnn_set_ = "default";
  std::int64_t running_trial_ = -1;
  std::mutex listeners_mutex_;           // listeners_ only: emit() runs under mutex_ too
  std::vector<std::function<void(const Json&)>> listeners_;

  std::atomic<bool> stopping_{false};
  std::thread events_;
};

}  // namespace softarm::server
