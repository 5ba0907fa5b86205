#include "server/requests.hpp"

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <initializer_list>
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
Error check_fields(const Json& body, std::initializer_list<std::string_view> allowed) {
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

Error read_vec3(const Json& value, std::string_view key, control::Vec3& out) {
  if (!value.is_array() || value.size() != 3)
    return bad_request(quote_name(key) + " must be an array of 3 numbers");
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
  const auto& name = value.get_ref<const std::string&>();
  if (name == "integral") {
    out = control::EstimatorKind::kIntegral;
  } else if (name == "rbfnn") {
    out = control::EstimatorKind::kRbfnn;
  } else {
    return invalid_value(key, "must be \"integral\" or \"rbfnn\"");
  }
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

}  // namespace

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

std::optional<std::string> gain_name(std::string_view key) {
  if (key == "kI") return "ki";  // SPEC's spelling
  for (std::string_view name : {"kp", "km", "kv", "alpha", "ki"})
    if (key == name) return std::string(name);
  return std::nullopt;
}

Parsed<GainsRequest> parse_gains_request(const Json& body) {
  if (Error e = check_fields(body, {"kp", "km", "kv", "alpha", "ki", "kI", "force"})) return *e;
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
  if (request.gains.empty()) return bad_request("give at least one of kp, km, kv, alpha, ki");
  if (const Json* value = field(body, "force")) {
    if (Error e = read_bool(*value, "force", request.force)) return *e;
  }
  return request;
}

Parsed<EstimatorRequest> parse_estimator_request(const Json& body) {
  if (Error e = check_fields(body, {"estimator", "rbfnn"})) return *e;
  EstimatorRequest request;
  const Json* estimator = field(body, "estimator");
  if (!estimator) return missing("estimator");
  if (Error e = read_estimator(*estimator, "estimator", request.estimator)) return *e;
  if (const Json* set = field(body, "rbfnn")) {
    if (Error e = read_rbfnn_set(*set, "rbfnn", request.rbfnn)) return *e;
  }
  return request;
}

Parsed<TargetRequest> parse_target_request(const Json& body) {
  if (Error e = check_fields(body, {"target_m"})) return *e;
  TargetRequest request;
  const Json* target = field(body, "target_m");
  if (!target) return missing("target_m");
  if (Error e = read_vec3(*target, "target_m", request.target_m)) return *e;
  return request;
}

Parsed<TrialRequest> parse_trial_request(const Json& body) {
  if (Error e = check_fields(body, {"name", "estimator", "target_m", "duration_s", "reset", "plan"})) return *e;
  TrialRequest request;
  const Json* name = field(body, "name");
  if (!name) return missing("name");
  if (Error e = read_name(*name, "name", request.name)) return *e;
  if (const Json* plan = field(body, "plan")) {
    if (!plan->is_object()) return bad_request("\"plan\" must be an object (preset, duration_s, steps)");
    for (const char* clash : {"target_m", "duration_s"})
      if (field(body, clash)) return bad_request(quote_name(clash) + " comes from the plan: give it in the plan's steps or duration_s");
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
    if (!name) return bad_request("unknown query parameter " + quote_name(key) + " (gains: kp, km, kv, alpha, ki or kI)");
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
    if (Error e = check_fields(message, {"type", "id", "target_m"})) return *e;
    const Json* target = field(message, "target_m");
    if (!target) return missing("target_m");
    if (Error e = read_vec3(*target, "target_m", out.target.target_m)) return *e;
  } else if (name == "estimator") {
    out.type = ClientMessageType::kEstimator;
    if (Error e = check_fields(message, {"type", "id", "estimator", "rbfnn"})) return *e;
    const Json* estimator = field(message, "estimator");
    if (!estimator) return missing("estimator");
    if (Error e = read_estimator(*estimator, "estimator", out.estimator.estimator)) return *e;
    if (const Json* set = field(message, "rbfnn")) {
      if (Error e = read_rbfnn_set(*set, "rbfnn", out.estimator.rbfnn)) return *e;
    }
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
