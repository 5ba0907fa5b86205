// Parsing and checking of request bodies (HTTP) and client messages (WebSocket) into the typed
// requests of api.hpp (SPEC §5). Errors are ApiResults ready to send:
//   400 bad_json       the text is not JSON (or nests deeper than kMaxJsonDepth);
//   400 bad_request    not an object, a field missing, of the wrong type or of the wrong shape,
//                      or fields this request does not know (every one is named, and listed in
//                      the error's "fields");
//   422 invalid_value  a number out of range or not finite (a JSON number beyond double, such as
//                      1e999, is caught while parsing), a string outside its allowed values or
//                      length; the error names the "field".
// An optional field given as null counts as absent.
#pragma once

#include <cstddef>
#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <utility>

#include "server/api.hpp"

namespace softarm::server {

inline constexpr std::size_t kMaxTrialNameChars = 200;  // UTF-8 code points
inline constexpr double kMaxTrialDurationS = 86400.0;
inline constexpr double kMaxDisturbanceForceN = 1.0;  // |F|
inline constexpr double kMaxDisturbanceDurationS = 60.0;
inline constexpr std::size_t kMaxMessageIdChars = 200;  // a string "id" of a client message
inline constexpr int kMaxJsonDepth = 32;                // nested arrays / objects

// Either a checked value or the error to answer with.
template <class T>
class Parsed {
 public:
  Parsed(T value) : value_(std::move(value)) {}          // NOLINT(google-explicit-constructor)
  Parsed(ApiResult error) : error_(std::move(error)) {}  // NOLINT(google-explicit-constructor)

  bool ok() const noexcept { return value_.has_value(); }
  explicit operator bool() const noexcept { return ok(); }
  T& value() { return *value_; }
  const T& value() const { return *value_; }
  const ApiResult& error() const { return error_; }

 private:
  std::optional<T> value_;
  ApiResult error_;
};

inline constexpr std::size_t kMaxPathWaypoints = 10000;

// A path (issue 10; README "Moving setpoints"); prefix names the field in errors ("path"):
//   {"kind":"sine", "axis":"x"|"y"|"z", "amplitude_m": >= 0, "period_s": (0, 86400],
//    "phase_rad"?: number (default 0), "center_m"?: [x,y,z]}
//   {"kind":"circle", "plane":"xy"|"xz"|"yz", "radius_m": >= 0, "period_s", "phase_rad"?, "center_m"?}
//   {"kind":"waypoints", "points":[[t_s,x_m,y_m,z_m], ...] (1..10000, t_s in [0, 86400] and
//    increasing), "interpolation"?: "linear" (default) | "min-jerk"}
// Every bad field is named ("path.amplitude_m"), all in one answer (details "fields").
Parsed<PathRequest> parse_path(const Json& value, std::string_view prefix = "path");

// Any JSON text (a body or a WebSocket message).
Parsed<Json> parse_json(std::string_view text);

// PUT /api/gains: {"kp","km","kv","alpha","ki" (or "kI"): numbers > 0 (any subset, at least one),
// "force"?: bool}.
Parsed<GainsRequest> parse_gains_request(const Json& body);
// A gain's name as the API takes it (kp, km, kv, alpha, ki; kI as SPEC spells it): the name the
// server uses (kI -> ki), or nullopt for any other key.
std::optional<std::string> gain_name(std::string_view key);
// PUT /api/estimator: {"estimator":"integral"|"rbfnn"|"rbfnn-residual"|"rbfnn-joint", "rbfnn"?:"paper"|"default",
// "anti_windup"?: bool, "shaping"?: bool}.
Parsed<EstimatorRequest> parse_estimator_request(const Json& body);
// POST /api/target: {"target_m":[x,y,z]} or {"path":{...}} (parse_path; centred on the current
// target unless it says "center_m").
Parsed<TargetRequest> parse_target_request(const Json& body);
// POST /api/trials: {"name": 1..200 characters without control characters, "estimator",
// "target_m"?, "path"? (parse_path; its centre defaults to target_m, else the current target),
// "duration_s"? in (0, 86400], "reset"?: bool}, or with a plan {"name", "plan": {...},
// "estimator"? (replaces the estimator of the plan's step at 0 s), "reset"?}: the plan sets the
// duration, targets and paths (400 with target_m, path or duration_s); the plan's own problems
// are the Api's to check (one 422 listing them all).
Parsed<TrialRequest> parse_trial_request(const Json& body);
// POST /api/tune: {"estimator"?, "targets_m"?: [[x,y,z], ...] (1..kMaxTuneTargets), "plan"?: {...}
// (not with targets_m or duration_s; checked by the Api), "budget"?: runs in 1..kMaxApiTuneBudget,
// "duration_s"? in (0, kMaxTuneDurationS]}; {} tunes the preset's default scenario.
inline constexpr std::size_t kMaxTuneTargets = 64;
inline constexpr int kMaxApiTuneBudget = 5000;
inline constexpr double kMaxTuneDurationS = 600.0;
Parsed<TuneRequest> parse_tune_request(const Json& body);
// POST /api/disturbance: {"force_n":[fx,fy,fz] with |F| <= 1 N, "duration_s" in (0, 60]}.
Parsed<DisturbanceRequest> parse_disturbance_request(const Json& body);

// GET /api/stability?kp=..&km=..: the gains to try (any subset of the names gain_name takes; a
// "token" parameter is ignored), each a plain decimal number as parse_decimal takes it: 400
// bad_request for an unknown name, 422 invalid_value for any other value.
Parsed<GainsRequest> parse_stability_query(const std::map<std::string, std::string>& query);
// GET /api/trials?limit=N&before=ID: decimal integers, limit in 1..TrialPage::kMaxLimit (default
// TrialPage::kDefaultLimit), before > 0 (default: none); 400 bad_request for another parameter
// or a value that is not an integer, 422 invalid_value out of range.
Parsed<TrialPage> parse_trial_page(const std::map<std::string, std::string>& query);
// A number as a query gives it: optional '-', digits, optionally '.' and digits, optionally an
// exponent ("0.2", "-1", "2e-3"); nullopt for anything else ("0x10", "inf", " 1", "1.", "+1")
// and for values beyond double.
std::optional<double> parse_decimal(std::string_view text);

enum class ClientMessageType { kTarget, kEstimator, kAcquire, kRelease, kPing, kEstop };

const char* to_string(ClientMessageType type) noexcept;

// A WebSocket client message: {"type":"target","target_m":[...]}, {"type":"estimator",
// "estimator":..,"rbfnn"?}, {"type":"acquire"}, {"type":"release"}, {"type":"ping"},
// {"type":"estop"}; each may carry an "id" (number or string) that the answer echoes.
struct ClientMessage {
  ClientMessageType type = ClientMessageType::kPing;
  Json id = nullptr;           // null when absent
  TargetRequest target;        // kTarget
  EstimatorRequest estimator;  // kEstimator
};

Parsed<ClientMessage> parse_client_message(const Json& message);
// The "id" to echo in the answer, also when the rest of the message is wrong: a number or a
// string of at most kMaxMessageIdChars, else null.
Json client_message_id(const Json& message);

}  // namespace softarm::server
