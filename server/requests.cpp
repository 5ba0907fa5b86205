#include "server/requests.hpp"

#include <algorithm>
#include <array>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <initializer_list>
#include <span>
#include <string>
#include <vector>

namespace softarm::server {
namespace {

using Error = std::optional<ApiResult>;

std::string quote_name(std::string_view text) {
  return Json(std::string(text)).dump(-1, ' ', false, Json::error_handler_t::replace);
}

ApiResult bad_request(std::string message, Json details = Json::object()) {
  return api_error(400, "bad_request", std::move(message), std::move(details));
}

ApiResult invalid_value(std::string_view field, const std::string& message) {
  Json details = Json::object();
  details["field"] = std::string(field);
  return api_error(422, "invalid_value", quote_name(field) + " " + message, std::move(details));
}

// The body must be an object whose keys are all in allowed; every other key is named.
Error check_fields(const Json& body, std::span<const std::string_view> allowed) {
  if (!body.is_object()) return bad_request("the body must be a JSON object");
  std::vector<std::string> unknown;
  for (const auto& item : body.items()) {
    bool known = false;
    for (std::string_view name : allowed) known = known || item.key() == name;
    if (!known) unknown.push_back(item.key());
  }
  if (unknown.empty()) return std::nullopt;
  std::string message = unknown.size() == 1 ? "unknown field " : "unknown fields ";
  for (std::size_t i = 0; i < unknown.size(); ++i) message += (i ? ", " : "") + quote_name(unknown[i]);
  message += " (allowed: ";
  bool first = true;
  for (std::string_view name : allowed) {
    message += (first ? "" : ", ") + std::string(name);
    first = false;
  }
  message += ")";
  Json details = Json::object();
  details["fields"] = unknown;
  return bad_request(std::move(message), std::move(details));
}

Error check_fields(const Json& body, std::initializer_list<std::string_view> allowed) {
  return check_fields(body, std::span<const std::string_view>(allowed.begin(), allowed.size()));
}

// Present and not null.
const Json* field(const Json& body, std::string_view key) {
  const auto it = body.find(key);
  if (it == body.end() || it->is_null()) return nullptr;
  return &*it;
}

ApiResult missing(std::string_view key) { return bad_request("missing field " + quote_name(key)); }

Error read_number(const Json& value, std::string_view key, double& out) {
  if (!value.is_number()) return bad_request(quote_name(key) + " must be a number");
  out = value.get<double>();
  if (!std::isfinite(out)) return invalid_value(key, "must be finite");
  return std::nullopt;
}

Error read_positive(const Json& value, std::string_view key, double max, double& out) {
  if (Error e = read_number(value, key, out)) return e;
  if (!(out > 0.0)) return invalid_value(key, "must be > 0");
  if (out > max) return invalid_value(key, "must be <= " + Json(max).dump());
  return std::nullopt;
}

Error read_bool(const Json& value, std::string_view key, bool& out) {
  if (!value.is_boolean()) return bad_request(quote_name(key) + " must be true or false");
  out = value.get<bool>();
  return std::nullopt;
}

// An optional switch of the body: left out, `out` stays unset (the setting is kept).
Error read_optional_bool(const Json& body, std::string_view key, std::optional<bool>& out) {
  const Json* value = field(body, key);
  if (!value) return std::nullopt;
  bool on = false;
  if (Error e = read_bool(*value, key, on)) return e;
  out = on;
  return std::nullopt;
}

Error read_vec3(const Json& value, std::string_view key, control::Vec3& out) {
  if (!value.is_array() || value.size() != 3) return bad_request(quote_name(key) + " must be an array of 3 numbers");
  for (int i = 0; i < 3; ++i) {
    const Json& element = value[static_cast<std::size_t>(i)];
    if (!element.is_number()) return bad_request(quote_name(key) + " must be an array of 3 numbers");
    out[i] = element.get<double>();
    if (!std::isfinite(out[i])) return invalid_value(key, "must hold finite numbers");
  }
  return std::nullopt;
}

Error read_estimator(const Json& value, std::string_view key, control::EstimatorKind& out) {
  if (!value.is_string()) return bad_request(quote_name(key) + " must be a string");
  const auto kind = control::estimator_from_string(value.get_ref<const std::string&>());
  if (!kind) return invalid_value(key, std::string("must be one of ") + control::estimator_names());
  out = *kind;
  return std::nullopt;
}

Error read_rbfnn_set(const Json& value, std::string_view key, std::optional<std::string>& out) {
  if (!value.is_string()) return bad_request(quote_name(key) + " must be a string");
  const auto& name = value.get_ref<const std::string&>();
  if (name != "paper" && name != "default") return invalid_value(key, "must be \"paper\" or \"default\"");
  out = name;
  return std::nullopt;
}

// UTF-8 code points; the JSON parser has already refused invalid UTF-8.
std::size_t code_points(std::string_view text) {
  std::size_t n = 0;
  for (const char c : text) n += (static_cast<unsigned char>(c) & 0xC0) != 0x80;
  return n;
}

Error read_name(const Json& value, std::string_view key, std::string& out) {
  if (!value.is_string()) return bad_request(quote_name(key) + " must be a string");
  const auto& name = value.get_ref<const std::string&>();
  const std::size_t n = code_points(name);
  if (n < 1 || n > kMaxTrialNameChars)
    return invalid_value(key, "must be 1 to " + std::to_string(kMaxTrialNameChars) + " characters");
  for (const char c : name) {
    const auto byte = static_cast<unsigned char>(c);
    if (byte < 0x20 || byte == 0x7F) return invalid_value(key, "must not contain control characters");
  }
  out = name;
  return std::nullopt;
}

// Arrays and objects nested deeper than max_depth (outside strings).
bool nests_deeper_than(std::string_view text, int max_depth) {
  int depth = 0;
  bool in_string = false;
  bool escaped = false;
  for (const char c : text) {
    if (in_string) {
      if (escaped) {
        escaped = false;
      } else if (c == '\\') {
        escaped = true;
      } else if (c == '"') {
        in_string = false;
      }
    } else if (c == '"') {
      in_string = true;
    } else if (c == '[' || c == '{') {
      if (++depth > max_depth) return true;
    } else if (c == ']' || c == '}') {
      --depth;
    }
  }
  return false;
}

// nlohmann's messages start with "[json.exception.parse_error.101] ".
std::string exception_message(const std::exception& e) {
  std::string_view text = e.what();
  if (!text.empty() && text.front() == '[') {
    const auto end = text.find("] ");
    if (end != std::string_view::npos) text.remove_prefix(end + 2);
  }
  return std::string(text);
}

// Every problem of a nested object, collected so that one answer names every bad field.
class Problems {
 public:
  void bad(std::string field, const std::string& message) {
    shape_ = true;
    add(std::move(field), message);
  }
  void invalid(std::string field, const std::string& message) { add(std::move(field), message); }
  bool empty() const noexcept { return fields_.empty(); }
  // 400 bad_request when any field has the wrong type or shape (or is missing or unknown), else
  // 422 invalid_value; "fields" lists them all, "field" is the first.
  ApiResult result() const {
    std::string message;
    for (std::size_t i = 0; i < messages_.size(); ++i) message += (i ? "; " : "") + messages_[i];
    Json details = Json::object();
    details["field"] = fields_.front();
    details["fields"] = fields_;
    return shape_ ? bad_request(std::move(message), std::move(details))
                  : api_error(422, "invalid_value", std::move(message), std::move(details));
  }

 private:
  void add(std::string field, const std::string& message) {
    messages_.push_back(quote_name(field) + " " + message);
    fields_.push_back(std::move(field));
  }
  bool shape_ = false;
  std::vector<std::string> messages_;
  std::vector<std::string> fields_;
};

}  // namespace

Parsed<PathRequest> parse_path(const Json& value, std::string_view prefix) {
  const std::string base(prefix);
  const auto name = [&](std::string_view key) { return base + "." + std::string(key); };
  Problems problems;
  if (!value.is_object()) {
    problems.bad(base,
                 "must be an object such as {\"kind\":\"sine\",\"axis\":\"x\",\"amplitude_m\":0.003,"
                 "\"period_s\":10}");
    return problems.result();
  }
  PathRequest out;
  const Json* kind = field(value, "kind");
  std::vector<std::string_view> allowed{"kind"};
  if (!kind) {
    problems.bad(name("kind"), "is missing (sine, circle or waypoints)");
    return problems.result();
  }
  const std::string kind_name = kind->is_string() ? kind->get<std::string>() : std::string();
  if (kind_name == "sine") {
    out.kind = control::PathKind::kSine;
    allowed = {"kind", "axis", "amplitude_m", "period_s", "phase_rad", "center_m"};
  } else if (kind_name == "circle") {
    out.kind = control::PathKind::kCircle;
    allowed = {"kind", "plane", "radius_m", "period_s", "phase_rad", "center_m"};
  } else if (kind_name == "waypoints") {
    out.kind = control::PathKind::kWaypoints;
    allowed = {"kind", "points", "interpolation"};
  } else {
    problems.bad(name("kind"), "must be \"sine\", \"circle\" or \"waypoints\"");
    return problems.result();
  }
  for (const auto& item : value.items()) {
    if (std::find(allowed.begin(), allowed.end(), item.key()) != allowed.end()) continue;
    std::string list;
    for (std::string_view a : allowed) list += (list.empty() ? "" : ", ") + std::string(a);
    problems.bad(name(item.key()), "is not a field of a " + kind_name + " path (allowed: " + list + ")");
  }
  // A required or optional number; `check` returns an error text for a bad value.
  const auto number = [&](std::string_view key, bool required, double& slot, auto check) {
    const Json* v = field(value, key);
    if (!v) {
      if (required) problems.bad(name(key), "is missing");
      return;
    }
    if (!v->is_number()) return problems.bad(name(key), "must be a number");
    slot = v->get<double>();
    if (!std::isfinite(slot)) return problems.invalid(name(key), "must be finite");
    if (const char* error = check(slot)) problems.invalid(name(key), error);
  };
  const auto non_negative = [](double x) -> const char* { return x >= 0.0 ? nullptr : "must be >= 0"; };
  const auto period = [](double x) -> const char* {
    return !(x > 0.0) ? "must be > 0" : x > kMaxTrialDurationS ? "must be <= 86400" : nullptr;
  };
  const auto any = [](double) -> const char* { return nullptr; };
  if (out.kind != control::PathKind::kWaypoints) {
    number("period_s", true, out.period_s, period);
    number("phase_rad", false, out.phase_rad, any);
    if (const Json* center = field(value, "center_m")) {
      control::Vec3 c = control::Vec3::Zero();
      if (Error e = read_vec3(*center, name("center_m"), c)) {
        if (e->status == 400)
          problems.bad(name("center_m"), "must be an array of 3 numbers");
        else
          problems.invalid(name("center_m"), "must hold finite numbers");
      } else {
        out.center_m = c;
      }
    }
  }
  if (out.kind == control::PathKind::kSine) {
    number("amplitude_m", true, out.amplitude_m, non_negative);
    const Json* axis = field(value, "axis");
    const std::string a = axis && axis->is_string() ? axis->get<std::string>() : std::string();
    if (!axis) {
      problems.bad(name("axis"), "is missing (x, y or z)");
    } else if (!axis->is_string()) {
      problems.bad(name("axis"), "must be a string: x, y or z");
    } else if (a == "x" || a == "y" || a == "z") {
      out.axis = a[0] - 'x';
    } else {
      problems.invalid(name("axis"), "must be \"x\", \"y\" or \"z\"");
    }
  } else if (out.kind == control::PathKind::kCircle) {
    number("radius_m", true, out.amplitude_m, non_negative);
    const Json* plane = field(value, "plane");
    const std::string p = plane && plane->is_string() ? plane->get<std::string>() : std::string();
    if (!plane) {
      problems.bad(name("plane"), "is missing (xy, xz or yz)");
    } else if (!plane->is_string()) {
      problems.bad(name("plane"), "must be a string: xy, xz or yz");
    } else if (p == "xy" || p == "xz" || p == "yz") {
      out.axis = p[0] - 'x';
      out.axis_b = p[1] - 'x';
    } else {
      problems.invalid(name("plane"), "must be \"xy\", \"xz\" or \"yz\"");
    }
  } else {
    if (const Json* interpolation = field(value, "interpolation")) {
      const std::string i = interpolation->is_string() ? interpolation->get<std::string>() : std::string();
      if (!interpolation->is_string()) {
        problems.bad(name("interpolation"), "must be a string: linear or min-jerk");
      } else if (i == "linear" || i == "min-jerk") {
        out.interpolation = i == "linear" ? control::Interpolation::kLinear : control::Interpolation::kMinJerk;
      } else {
        problems.invalid(name("interpolation"), "must be \"linear\" or \"min-jerk\"");
      }
    }
    const Json* points = field(value, "points");
    if (!points) {
      problems.bad(name("points"), "is missing ([[t_s, x, y, z], ...])");
    } else if (!points->is_array() || points->empty()) {
      problems.bad(name("points"), "must be a non-empty array of [t_s, x, y, z]");
    } else if (points->size() > kMaxPathWaypoints) {
      problems.invalid(name("points"), "must hold at most " + std::to_string(kMaxPathWaypoints) + " waypoints");
    } else {
      for (std::size_t i = 0; i < points->size(); ++i) {
        const Json& p = (*points)[i];
        const std::string where = name("points") + "[" + std::to_string(i) + "]";
        const bool shape = p.is_array() && p.size() == 4 &&
                           std::all_of(p.begin(), p.end(), [](const Json& x) { return x.is_number(); });
        if (!shape) {
          problems.bad(where, "must be [t_s, x_m, y_m, z_m] (4 numbers)");
          continue;
        }
        control::Waypoint w{p[0].get<double>(),
                            control::Vec3(p[1].get<double>(), p[2].get<double>(), p[3].get<double>())};
        if (!std::isfinite(w.t_s) || !w.position_m.allFinite()) {
          problems.invalid(where, "must hold finite numbers");
        } else if (w.t_s < 0.0 || w.t_s > kMaxTrialDurationS) {
          problems.invalid(where, "t_s must be in [0, 86400]");
        } else if (!out.points.empty() && !(w.t_s > out.points.back().t_s)) {
          problems.invalid(where, "t_s must be later than the waypoint before");
        }
        out.points.push_back(w);
      }
    }
  }
  if (!problems.empty()) return problems.result();
  return out;
}

Parsed<Json> parse_json(std::string_view text) {
  if (nests_deeper_than(text, kMaxJsonDepth))
    return api_error(400, "bad_json", "JSON nested deeper than " + std::to_string(kMaxJsonDepth) + " levels");
  try {
    return Json::parse(text);
  } catch (const Json::out_of_range& e) {
    // 406: a number beyond double (1e999) – the closest JSON gets to carrying an infinity.
    return api_error(422, "invalid_value", exception_message(e));
  } catch (const Json::exception& e) {
    return api_error(400, "bad_json", exception_message(e));
  }
}

// "kp, km, kv, alpha, ki", for messages.
std::string gain_names_text() {
  std::string text;
  for (const control::GainField& g : control::kGainFields) text += (text.empty() ? "" : ", ") + std::string(g.name);
  return text;
}

std::optional<std::string> gain_name(std::string_view key) {
  if (key == "kI") return "ki";  // SPEC's spelling
  if (control::find_gain(key)) return std::string(key);
  return std::nullopt;
}

Parsed<GainsRequest> parse_gains_request(const Json& body) {
  static constexpr auto allowed = [] {
    std::array<std::string_view, control::kGainFields.size() + 2> names{};
    for (std::size_t i = 0; i < control::kGainFields.size(); ++i) names[i] = control::kGainFields[i].name;
    names[control::kGainFields.size()] = "kI";  // SPEC's spelling of ki
    names[control::kGainFields.size() + 1] = "force";
    return names;
  }();
  if (Error e = check_fields(body, allowed)) return *e;
  GainsRequest request;
  for (const auto& [key, value] : body.items()) {
    const std::optional<std::string> name = gain_name(key);
    if (!name) continue;  // "force"
    if (request.gains.count(*name)) return bad_request("ki and kI are the same gain: give one");
    double gain = 0.0;
    if (Error e = read_number(value, key, gain)) return *e;
    if (!(gain > 0.0)) return invalid_value(key, "must be > 0");
    request.gains[*name] = gain;
  }
  if (request.gains.empty()) return bad_request("give at least one of " + gain_names_text());
  if (const Json* value = field(body, "force")) {
    if (Error e = read_bool(*value, "force", request.force)) return *e;
  }
  return request;
}

Parsed<EstimatorRequest> parse_estimator_request(const Json& body) {
  if (Error e = check_fields(body, {"estimator", "rbfnn", "anti_windup", "shaping"})) return *e;
  EstimatorRequest request;
  const Json* estimator = field(body, "estimator");
  if (!estimator) return missing("estimator");
  if (Error e = read_estimator(*estimator, "estimator", request.estimator)) return *e;
  if (const Json* set = field(body, "rbfnn")) {
    if (Error e = read_rbfnn_set(*set, "rbfnn", request.rbfnn)) return *e;
  }
  if (const Json* value = field(body, "anti_windup")) {
    bool on = false;
    if (Error e = read_bool(*value, "anti_windup", on)) return *e;
    request.anti_windup = on;
  }
  if (Error e = read_optional_bool(body, "shaping", request.shaping)) return *e;
  return request;
}

Parsed<TargetRequest> parse_target_request(const Json& body) {
  if (Error e = check_fields(body, {"target_m", "path"})) return *e;
  TargetRequest request;
  const Json* target = field(body, "target_m");
  const Json* path = field(body, "path");
  if (target && path) return bad_request("give \"target_m\" or \"path\", not both");
  if (path) {
    Parsed<PathRequest> parsed = parse_path(*path);
    if (!parsed) return parsed.error();
    request.path = std::move(parsed.value());
    return request;
  }
  if (!target) return bad_request("missing field \"target_m\" (or \"path\")");
  if (Error e = read_vec3(*target, "target_m", request.target_m)) return *e;
  return request;
}

Parsed<TrialRequest> parse_trial_request(const Json& body) {
  if (Error e = check_fields(body, {"name", "estimator", "target_m", "path", "duration_s", "reset", "plan"})) return *e;
  TrialRequest request;
  const Json* name = field(body, "name");
  if (!name) return missing("name");
  if (Error e = read_name(*name, "name", request.name)) return *e;
  if (const Json* plan = field(body, "plan")) {
    if (!plan->is_object()) return bad_request("\"plan\" must be an object (preset, duration_s, steps)");
    for (const char* clash : {"target_m", "path", "duration_s"})
      if (field(body, clash))
        return bad_request(quote_name(clash) + " comes from the plan: give it in the plan's steps or duration_s");
    request.plan = *plan;
  }
  const Json* estimator = field(body, "estimator");
  if (!estimator && !request.plan) return missing("estimator");
  request.estimator_given = estimator != nullptr;
  if (estimator)
    if (Error e = read_estimator(*estimator, "estimator", request.estimator)) return *e;
  if (const Json* target = field(body, "target_m")) {
    control::Vec3 target_m = control::Vec3::Zero();
    if (Error e = read_vec3(*target, "target_m", target_m)) return *e;
    request.target_m = target_m;
  }
  if (const Json* path = field(body, "path")) {
    Parsed<PathRequest> parsed = parse_path(*path);
    if (!parsed) return parsed.error();
    request.path = std::move(parsed.value());
  }
  if (const Json* duration = field(body, "duration_s")) {
    double duration_s = 0.0;
    if (Error e = read_positive(*duration, "duration_s", kMaxTrialDurationS, duration_s)) return *e;
    request.duration_s = duration_s;
  }
  if (const Json* reset = field(body, "reset")) {
    if (Error e = read_bool(*reset, "reset", request.reset)) return *e;
  }
  return request;
}

Parsed<DisturbanceRequest> parse_disturbance_request(const Json& body) {
  if (Error e = check_fields(body, {"force_n", "duration_s"})) return *e;
  DisturbanceRequest request;
  const Json* force = field(body, "force_n");
  if (!force) return missing("force_n");
  if (Error e = read_vec3(*force, "force_n", request.force_n)) return *e;
  if (request.force_n.norm() > kMaxDisturbanceForceN)
    return invalid_value("force_n", "must have a magnitude <= " + Json(kMaxDisturbanceForceN).dump() + " N");
  const Json* duration = field(body, "duration_s");
  if (!duration) return missing("duration_s");
  if (Error e = read_positive(*duration, "duration_s", kMaxDisturbanceDurationS, request.duration_s)) return *e;
  return request;
}

Parsed<TuneRequest> parse_tune_request(const Json& body) {
  if (Error e = check_fields(body, {"estimator", "targets_m", "plan", "budget", "duration_s"})) return *e;
  TuneRequest request;
  if (const Json* estimator = field(body, "estimator")) {
    control::EstimatorKind kind{};
    if (Error e = read_estimator(*estimator, "estimator", kind)) return *e;
    request.estimator = kind;
  }
  if (const Json* targets = field(body, "targets_m")) {
    if (!targets->is_array()) return bad_request("\"targets_m\" must be an array of [x,y,z] targets");
    if (targets->empty() || targets->size() > kMaxTuneTargets)
      return invalid_value("targets_m", "must hold 1 to " + std::to_string(kMaxTuneTargets) + " targets");
    for (const Json& t : *targets) {
      control::Vec3 v;
      if (Error e = read_vec3(t, "targets_m", v)) return *e;
      request.targets_m.push_back(v);
    }
  }
  if (const Json* plan = field(body, "plan")) {
    if (!plan->is_object()) return bad_request("\"plan\" must be an object (a trial plan)");
    if (!request.targets_m.empty()) return bad_request("\"plan\" and \"targets_m\" exclude each other");
    request.plan = *plan;
  }
  if (const Json* budget = field(body, "budget")) {
    double runs = 0.0;
    if (Error e = read_positive(*budget, "budget", kMaxApiTuneBudget, runs)) return *e;
    if (runs != std::floor(runs)) return invalid_value("budget", "must be a whole number of runs");
    request.budget_runs = static_cast<int>(runs);
  }
  if (const Json* duration = field(body, "duration_s")) {
    if (request.plan) return bad_request("\"plan\" sets the duration; \"duration_s\" is for targets");
    double d = 0.0;
    if (Error e = read_positive(*duration, "duration_s", kMaxTuneDurationS, d)) return *e;
    request.duration_s = d;
  }
  return request;
}

std::optional<double> parse_decimal(std::string_view text) {
  std::size_t i = 0;
  auto digits = [&] {
    const std::size_t start = i;
    while (i < text.size() && text[i] >= '0' && text[i] <= '9') ++i;
    return i > start;
  };
  if (i < text.size() && text[i] == '-') ++i;
  if (!digits()) return std::nullopt;
  if (i < text.size() && text[i] == '.') {
    ++i;
    if (!digits()) return std::nullopt;
  }
  if (i < text.size() && (text[i] == 'e' || text[i] == 'E')) {
    ++i;
    if (i < text.size() && (text[i] == '+' || text[i] == '-')) ++i;
    if (!digits()) return std::nullopt;
  }
  if (i != text.size()) return std::nullopt;
  // The grammar above is a subset of what strtod reads, so it reads all of it.
  const std::string copy(text);
  errno = 0;
  const double value = std::strtod(copy.c_str(), nullptr);
  if (errno == ERANGE && std::isinf(value)) return std::nullopt;
  return value;
}

Parsed<GainsRequest> parse_stability_query(const std::map<std::string, std::string>& query) {
  GainsRequest proposed;
  for (const auto& [key, value] : query) {
    if (key == "token") continue;
    const std::optional<std::string> name = gain_name(key);
    if (!name)
      return bad_request("unknown query parameter " + quote_name(key) + " (gains: " + gain_names_text() + " or kI)");
    if (proposed.gains.count(*name)) return bad_request("ki and kI are the same gain: give one");
    const std::optional<double> number = parse_decimal(value);
    if (!number) return invalid_value(key, "must be a decimal number such as 0.2 or 2e-3, not " + quote_name(value));
    proposed.gains[*name] = *number;
  }
  return proposed;
}

Parsed<TrialPage> parse_trial_page(const std::map<std::string, std::string>& query) {
  TrialPage page;
  // Up to 18 digits: fits std::int64_t; longer is out of range anyway.
  auto integer = [](const std::string& text) -> std::optional<std::int64_t> {
    if (text.empty() || text.size() > 18) return std::nullopt;
    std::int64_t value = 0;
    for (const char c : text) {
      if (c < '0' || c > '9') return std::nullopt;
      value = value * 10 + (c - '0');
    }
    return value;
  };
  for (const auto& [key, value] : query) {
    if (key == "token") continue;
    if (key != "limit" && key != "before")
      return bad_request("unknown query parameter " + quote_name(key) + " (known: limit, before)");
    const bool digits_only = !value.empty() && value.find_first_not_of("0123456789") == std::string::npos;
    if (!digits_only) return bad_request(quote_name(key) + " must be a whole number, not " + quote_name(value));
    const std::optional<std::int64_t> number = integer(value);
    if (key == "limit") {
      if (!number || *number < 1 || *number > TrialPage::kMaxLimit)
        return invalid_value(key, "must be 1 to " + std::to_string(TrialPage::kMaxLimit));
      page.limit = static_cast<int>(*number);
    } else {
      if (!number || *number < 1) return invalid_value(key, "must be a trial id > 0");
      page.before = *number;
    }
  }
  return page;
}

const char* to_string(ClientMessageType type) noexcept {
  switch (type) {
    case ClientMessageType::kTarget: return "target";
    case ClientMessageType::kEstimator: return "estimator";
    case ClientMessageType::kAcquire: return "acquire";
    case ClientMessageType::kRelease: return "release";
    case ClientMessageType::kPing: return "ping";
    case ClientMessageType::kEstop: return "estop";
  }
  return "ping";
}

Json client_message_id(const Json& message) {
  if (!message.is_object()) return nullptr;
  const auto it = message.find("id");
  if (it == message.end()) return nullptr;
  if (it->is_number() && std::isfinite(it->get<double>())) return *it;
  if (it->is_string() && code_points(it->get_ref<const std::string&>()) <= kMaxMessageIdChars) return *it;
  return nullptr;
}

Parsed<ClientMessage> parse_client_message(const Json& message) {
  if (!message.is_object()) return bad_request("a message must be a JSON object");
  const Json* type = field(message, "type");
  if (!type) return missing("type");
  if (!type->is_string()) return bad_request("\"type\" must be a string");
  const auto& name = type->get_ref<const std::string&>();

  ClientMessage out;
  if (const Json* id = field(message, "id")) {
    if (!id->is_number() && !id->is_string()) return bad_request("\"id\" must be a number or a string");
    if (client_message_id(message).is_null())
      return bad_request("\"id\" must be at most " + std::to_string(kMaxMessageIdChars) + " characters");
    out.id = *id;
  }

  if (name == "target") {
    out.type = ClientMessageType::kTarget;
    if (Error e = check_fields(message, {"type", "id", "target_m", "path"})) return *e;
    const Json* target = field(message, "target_m");
    const Json* path = field(message, "path");
    if (target && path) return bad_request("give \"target_m\" or \"path\", not both");
    if (path) {
      Parsed<PathRequest> parsed = parse_path(*path);
      if (!parsed) return parsed.error();
      out.target.path = std::move(parsed.value());
    } else {
      if (!target) return bad_request("missing field \"target_m\" (or \"path\")");
      if (Error e = read_vec3(*target, "target_m", out.target.target_m)) return *e;
    }
  } else if (name == "estimator") {
    out.type = ClientMessageType::kEstimator;
    if (Error e = check_fields(message, {"type", "id", "estimator", "rbfnn", "anti_windup", "shaping"})) return *e;
    const Json* estimator = field(message, "estimator");
    if (!estimator) return missing("estimator");
    if (Error e = read_estimator(*estimator, "estimator", out.estimator.estimator)) return *e;
    if (const Json* set = field(message, "rbfnn")) {
      if (Error e = read_rbfnn_set(*set, "rbfnn", out.estimator.rbfnn)) return *e;
    }
    if (const Json* value = field(message, "anti_windup")) {
      bool on = false;
      if (Error e = read_bool(*value, "anti_windup", on)) return *e;
      out.estimator.anti_windup = on;
    }
    if (Error e = read_optional_bool(message, "shaping", out.estimator.shaping)) return *e;
  } else if (name == "acquire" || name == "release" || name == "ping" || name == "estop") {
    out.type = name == "acquire"   ? ClientMessageType::kAcquire
               : name == "release" ? ClientMessageType::kRelease
               : name == "estop"   ? ClientMessageType::kEstop
                                   : ClientMessageType::kPing;
    if (Error e = check_fields(message, {"type", "id"})) return *e;
  } else {
    return bad_request("unknown message type " + quote_name(name) +
                       " (known: target, estimator, acquire, release, ping, estop)");
  }
  return out;
}

}  // namespace softarm::server
