// What the HTTP / WebSocket layer asks of the running controller (SPEC §5). The transport
// (server/http_*.cpp) parses and checks request bodies into the typed requests below, handles
// access (token, Origin, operator lease) and streams; an Api implementation (server/app.cpp)
// does the rest. Every method is thread-safe and may be called from any network thread; none
// blocks the control loop.
#pragma once

#include <nlohmann/json.hpp>

#include <cstdint>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "control/kinematics.hpp"
#include "control/path.hpp"
#include "control/types.hpp"

namespace softarm::server {

using Json = nlohmann::ordered_json;

// status >= 400: body is {"error":{"code":..., "message":..., ...details}}.
struct ApiResult {
  int status = 200;
  Json body = Json::object();
};

ApiResult api_error(int status, std::string code, std::string message, Json details = Json::object());

struct GainsRequest {
  std::map<std::string, double> gains;  // kp, km, kv, alpha, ki: any subset
  bool force = false;                   // apply even if the stability report fails
};

struct EstimatorRequest {
  control::EstimatorKind estimator = control::EstimatorKind::kIntegral;
  std::optional<std::string> rbfnn;  // "paper" | "default"
  std::optional<bool> anti_windup;   // unset: keep the current setting (Preset::anti_windup)
  std::optional<bool> shaping{};     // unset: keep the current setting (Preset::shaping)
};

// A moving setpoint as the API takes it (server/requests.hpp, parse_path): the centre may be
// left to the server (the current target, or the rest pose), so it is built into a
// control::Path by make_path once that is known.
struct PathRequest {
  control::PathKind kind = control::PathKind::kSine;
  int axis = 0;              // sine: 0 x, 1 y, 2 z; circle: first axis of the plane
  int axis_b = 1;            // circle: second axis of the plane
  double amplitude_m = 0.0;  // sine amplitude or circle radius
  double period_s = 1.0;
  double phase_rad = 0.0;
  std::optional<control::Vec3> center_m;  // sine, circle
  std::vector<control::Waypoint> points;  // waypoints
  control::Interpolation interpolation = control::Interpolation::kLinear;
};

// Not real-time. Throws std::invalid_argument for what parse_path has not already refused.
control::Path make_path(const PathRequest& request, const control::Vec3& default_center_m);
// The API's JSON of a path (what parse_path reads back to the same path), centre included.
Json path_json(const control::Path& path);

struct TargetRequest {
  control::Vec3 target_m = control::Vec3::Zero();
  std::optional<PathRequest> path;  // when set, target_m is unused
};

struct TrialRequest {
  std::string name;
  control::EstimatorKind estimator = control::EstimatorKind::kIntegral;
  bool estimator_given = true;  // false: a plan's trial without "estimator"
  std::optional<control::Vec3> target_m;
  std::optional<PathRequest> path;  // a sine's or circle's centre defaults to target_m
  std::optional<double> duration_s;
  bool reset = true;         // sim: back to rest first
  std::optional<Json> plan;  // a trial plan (server/plan.hpp), checked by the Api
};

// GET /api/trials?limit=N&before=ID: the newest `limit` trials with an id below `before` (all
// ids when unset), listed by id.
struct TrialPage {
  static constexpr int kDefaultLimit = 200;
  static constexpr int kMaxLimit = 1000;
  int limit = kDefaultLimit;           // 1..kMaxLimit
  std::optional<std::int64_t> before;  // > 0
};

struct DisturbanceRequest {
  control::Vec3 force_n = control::Vec3::Zero();
  double duration_s = 0.0;
};

// POST /api/tune (README "Tune"): a background tune on a simulated copy of the server's preset,
// around the gains in force; every field may be left to the server.
struct TuneRequest {
  std::optional<control::EstimatorKind> estimator;  // default: the estimator in force
  std::vector<control::Vec3> targets_m;             // default: the preset's small set
  std::optional<Json> plan;                         // a trial plan as the scenario instead
  std::optional<int> budget_runs;                   // default: kDefaultTuneBudgetRuns
  std::optional<double> duration_s;                 // per run (targets only)
};

class Api {
 public:
  virtual ~Api() = default;

  virtual Json health() = 0;  // {"status":"ok","version","preset","plant"}
  // The latest state message (SPEC §5). Lock-free or nearly (no lock held across other work, no
  // database): the transport calls it on its network threads for the 50 Hz stream.
  virtual Json state() = 0;
  virtual Json config() = 0;
  virtual Json stability() = 0;
  // The report for the current gains changed by `proposed` (nothing is applied): a dry run of
  // PUT /api/gains. 422 for invalid values.
  virtual ApiResult stability_of(const GainsRequest& proposed) = 0;
  // {"fmas":N,"points_m":[[x,y,z],...]}: model tips sampled over the joint limits (the reachable
  // workspace targets are checked against), for drawing it.
  virtual Json workspace() = 0;
  virtual ApiResult put_gains(const GainsRequest& request) = 0;  // 422 + report if unstable
  virtual ApiResult put_estimator(const EstimatorRequest& request) = 0;
  virtual ApiResult post_target(const TargetRequest& request) = 0;  // 422 + nearest if unreachable
  virtual ApiResult post_trial(const TrialRequest& request) = 0;    // 201 {"id"}; 409 if running
  virtual ApiResult stop_trial(std::int64_t id) = 0;
  // {"trials":[...],"total":N,"next_before":ID|null}: next_before pages on to older trials.
  virtual ApiResult list_trials(const TrialPage& page) = 0;
  virtual ApiResult get_trial(std::int64_t id) = 0;
  virtual ApiResult delete_trial(std::int64_t id) = 0;
  virtual ApiResult post_disturbance(const DisturbanceRequest& request) = 0;  // 409 on hardware
  // Lock-free and wait-free (no pool, lock, allocation on the loop side or database): the
  // transport calls it on its network thread as soon as the request is read, so the e-stop
  // never waits behind other work. The loop acts on it at its next tick.
  virtual ApiResult post_estop() = 0;
  virtual ApiResult post_estop_reset() = 0;
  virtual std::string metrics_text() = 0;  // Prometheus text format

  // Streams every sample of a trial as "csv", "json" or "mcap" (server/mcap_export.hpp) in chunks to sink (which
  // returns false to stop, e.g. the client went away). Returns 404 before the first chunk if there is no such trial.
  virtual ApiResult export_samples(std::int64_t id, std::string_view format,
                                   const std::function<bool(std::string_view chunk)>& sink) = 0;
  // PNG figure of a trial; query: signals, width, height, compare (another trial id).
  virtual ApiResult plot_png(std::int64_t id, const std::map<std::string, std::string>& query, std::string& png) = 0;

  // POST /api/tune: 202 and the job's status (one at a time: 409 tune_running); GET /api/tune:
  // its status, progress and, when done, the result; DELETE /api/tune: cancels it. An Api without
  // a tuner answers 404.
  virtual ApiResult post_tune(const TuneRequest& request);
  virtual ApiResult get_tune();
  virtual ApiResult delete_tune();

  // Events ({"type":"event","event":"trial"|"estimator"|"fault"|"estop",...}) as they happen,
  // called from a non-real-time thread of the implementation.
  virtual void on_event(std::function<void(const Json& event)> callback) = 0;

  // The kinematic model the state's theta and phi bend (the Foxglove scene draws the arm with
  // it); an Api without one has no arm scene.
  virtual std::optional<control::ChainModel> chain_model() { return std::nullopt; }
};

}  // namespace softarm::server
