#include "server/foxglove_session.hpp"

#include <boost/asio/post.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http/field.hpp>
#include <boost/beast/websocket.hpp>

#include <algorithm>
#include <chrono>
#include <exception>
#include <limits>

#include "server/http_util.hpp"
#include "server/requests.hpp"

namespace softarm::server {

namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;
using namespace std::chrono_literals;
using http_util::dump;

namespace {

constexpr int kWarning = 1;
constexpr int kError = 2;
constexpr unsigned char kMessageDataOp = 0x01;  // server: message data; client: client message data
constexpr unsigned char kTimeOp = 0x02;

// The channel ids this server advertises: the channel's index + 1.
std::uint32_t channel_id(int index) { return static_cast<std::uint32_t>(index) + 1; }

void put_le(std::uint64_t v, int bytes, unsigned char* out) {
  for (int i = 0; i < bytes; ++i) out[i] = static_cast<unsigned char>(v >> (8 * i));
}

std::uint32_t get_le32(std::string_view data, std::size_t at) {
  std::uint32_t v = 0;
  for (int i = 0; i < 4; ++i) v |= static_cast<std::uint32_t>(static_cast<unsigned char>(data[at + i])) << (8 * i);
  return v;
}

// A uint32 id (false for anything else). Not an optional: GCC 12 sees one as maybe
// uninitialised once it is a map key.
bool as_u32(const Json& value, std::uint32_t& out) {
  if (!value.is_number_integer()) return false;
  if (value.is_number_unsigned()) {
    const auto v = value.get<std::uint64_t>();
    if (v > std::numeric_limits<std::uint32_t>::max()) return false;
    out = static_cast<std::uint32_t>(v);
    return true;
  }
  const auto v = value.get<std::int64_t>();
  if (v < 0 || v > static_cast<std::int64_t>(std::numeric_limits<std::uint32_t>::max())) return false;
  out = static_cast<std::uint32_t>(v);
  return true;
}

// A field of an object entry as a uint32.
bool field_u32(const Json& entry, const char* name, std::uint32_t& out) {
  return entry.is_object() && entry.contains(name) && as_u32(entry[name], out);
}

// The request's "id" as the protocol's string ids (a number is written out), or null.
Json request_id(const Json& message) {
  const auto id = message.find("id");
  if (id == message.end() || id->is_null()) return nullptr;
  if (id->is_string()) return *id;
  return id->dump();
}

// "code: message" of an Api error (or of a parser's), what every refusal's status starts with.
std::string error_text(const ApiResult& result, const std::string& about = {}) {
  const auto error = result.body.find("error");
  const Json& e = error != result.body.end() ? *error : result.body;
  const std::string code = e.value("code", std::string("error"));
  std::string text = code + ": " + (about.empty() ? "" : about + ": ") + e.value("message", std::string());
  if (code == "unstable_gains") {
    // The report's summary: which conditions fail.
    std::string failing;
    if (const auto report = e.find("report"); report != e.end() && report->contains("inequalities")) {
      for (const Json& q : (*report)["inequalities"]) {
        if (q.value("holds", true)) continue;
        if (!failing.empty()) failing += ", ";
        failing += q.value("id", std::string("?")) + " (" + q.value("expression", std::string()) + ")";
      }
    }
    if (!failing.empty()) text += "; failing: " + failing;
  }
  if (const auto nearest = e.find("nearest_m"); nearest != e.end()) text += "; nearest_m " + nearest->dump();
  return text;
}

std::string joined(const std::vector<std::string>& names) {
  std::string out;
  for (const std::string& name : names) out += (out.empty() ? "" : ", ") + name;
  return out;
}

const std::string& session_id() {
  // One per process: a client that reconnects to the same server sees the same id.
  static const std::string id = generate_token().substr(0, 16);
  return id;
}

}  // namespace

const std::vector<std::string>& foxglove_parameter_names() {
  static const std::vector<std::string> names = [] {
    std::vector<std::string> out;
    for (const control::GainField& gain : control::kGainFields) out.push_back("gains." + std::string(gain.name));
    out.insert(out.end(), {"estimator", "rbfnn", "anti_windup", "shaping"});
    return out;
  }();
  return names;
}

namespace {

Json parameter(const std::string& name, const Json& value) {
  Json p = Json::object();
  p["name"] = name;
  p["value"] = value;
  if (name.starts_with("gains.") && value.is_number()) p["type"] = "float64";
  return p;
}

Json parameter_value(const Json& config, const std::string& name) {
  if (name.starts_with("gains.")) return config["gains"].value(name.substr(6), Json(nullptr));
  if (name == "rbfnn") return config["rbfnn"].value("set", Json(nullptr));
  return config.value(name, Json(nullptr));
}

bool known_parameter(const std::string& name) {
  const auto& names = foxglove_parameter_names();
  return std::find(names.begin(), names.end(), name) != names.end();
}

}  // namespace

Json foxglove_parameters(const Json& config, const std::vector<std::string>& names) {
  Json out = Json::array();
  for (const std::string& name : names.empty() ? foxglove_parameter_names() : names)
    if (known_parameter(name)) out.push_back(parameter(name, parameter_value(config, name)));
  return out;
}

std::vector<Json> foxglove_parameters_of_event(const Json& event) {
  std::vector<Json> out;
  const std::string kind = event.value("event", std::string());
  if (kind == "gains" && event.contains("gains") && event["gains"].is_object()) {
    for (const auto& [gain, value] : event["gains"].items()) out.push_back(parameter("gains." + gain, value));
  } else if (kind == "estimator") {
    for (const char* name : {"estimator", "rbfnn", "anti_windup", "shaping"})
      if (event.contains(name)) out.push_back(parameter(name, event[name]));
  }
  return out;
}

FoxgloveSession::FoxgloveSession(Hub& hub, tcp::socket&& socket, ConnectionSlot slot, std::string lease_key)
    : hub_(hub),
      ws_(std::move(socket)),
      slot_(std::move(slot)),
      id_(hub.next_client_id()),
      name_("foxglove-" + std::to_string(id_)),
      lease_key_(std::move(lease_key)),
      out_(hub, ws_, name_,
           {&hub.foxglove_sent, &hub.foxglove_replaced, &hub.foxglove_dropped_stalled, &hub.foxglove_dropped_overflow},
           {[this](beast::error_code ec, const char* what) { finish(ec, what); },
            [this] {
              if (paused_) maybe_read();
            }}),
      control_timer_(ws_.get_executor()) {}

FoxgloveSession::~FoxgloveSession() {
  hub_.remove_foxglove(id_);
  hub_.ws_closed();
}

void FoxgloveSession::run(const HttpRequest& req) {
  out_.set_owner(weak_from_this());
  WsOutbox::prepare(ws_, hub_, kFoxgloveSubprotocol);
  ws_.async_accept(req, beast::bind_front_handler(&FoxgloveSession::on_accept, shared_from_this()));
}

void FoxgloveSession::offer_tick(std::shared_ptr<const FoxgloveTick> tick) {
  net::post(ws_.get_executor(), [self = shared_from_this(), tick = std::move(tick)] {
    if (self->closed_ || !self->informed_) return;
    for (int c = 0; c < foxglove::kChannelCount; ++c) {
      if (!tick->payloads[c]) continue;
      if (const auto subscription = self->subscription_of(c))
        self->push_data(WsOutbox::Kind::kLatest, c, *subscription, tick->stamp_ns, tick->payloads[c]);
    }
    static const auto kEmpty = std::make_shared<const std::string>();
    WsOutbox::Message time;
    time.payload = kEmpty;
    time.kind = WsOutbox::Kind::kLatest;
    time.slot = kTimeSlot;
    time.binary = true;
    time.head[0] = kTimeOp;
    put_le(tick->stamp_ns, 8, time.head.data() + 1);
    time.head_bytes = 9;
    self->out_.push(std::move(time));
  });
}

void FoxgloveSession::offer_event(std::shared_ptr<const std::string> log_payload, std::uint64_t stamp_ns) {
  net::post(ws_.get_executor(), [self = shared_from_this(), log_payload = std::move(log_payload), stamp_ns]() mutable {
    if (self->closed_) return;
    if (const auto subscription = self->subscription_of(foxglove::kEvents))
      self->push_data(WsOutbox::Kind::kEvent, 0, *subscription, stamp_ns, std::move(log_payload));
  });
}

void FoxgloveSession::offer_parameters(std::shared_ptr<const FoxgloveParameterUpdate> update) {
  net::post(ws_.get_executor(), [self = shared_from_this(), update = std::move(update)] {
    if (self->closed_ || self->parameter_subscriptions_.empty()) return;
    Json parameters = Json::array();
    for (const Json& p : update->parameters)
      if (self->parameter_subscriptions_.contains(p["name"].get<std::string>())) parameters.push_back(p);
    if (parameters.empty()) return;
    Json message = Json::object();
    message["op"] = "parameterValues";
    message["parameters"] = std::move(parameters);
    WsOutbox::Message m;
    m.payload = std::make_shared<const std::string>(dump(message));
    m.kind = WsOutbox::Kind::kEvent;
    self->out_.push(std::move(m));
  });
}

void FoxgloveSession::close() {
  net::post(ws_.get_executor(), [self = shared_from_this()] { self->finish({}, nullptr); });
}

// serverInfo and the advertisement take the first two answers' places; health() is read on the
// client lane (as /ws's hello is). Messages are read meanwhile; their answers follow.
void FoxgloveSession::on_accept(beast::error_code ec) {
  if (ec) return finish(ec, "foxglove accept");
  accepted_ = true;
  hub_.add_foxglove(id_, weak_from_this());
  const std::uint64_t seq = out_.reserve_reply();
  Json advertise = Json::object();
  advertise["op"] = "advertise";
  advertise["channels"] = Json::array();
  for (int c = 0; c < foxglove::kChannelCount; ++c) {
    const foxglove::Channel& channel = foxglove::channels()[static_cast<std::size_t>(c)];
    Json entry = Json::object();
    entry["id"] = channel_id(c);
    entry["topic"] = channel.topic;
    entry["encoding"] = foxglove::kMessageEncoding;
    entry["schemaName"] = channel.schema_name;
    entry["schema"] = channel.schema;
    entry["schemaEncoding"] = foxglove::kSchemaEncoding;
    advertise["channels"].push_back(std::move(entry));
  }
  out_.fill_reply(out_.reserve_reply(), std::make_shared<const std::string>(dump(advertise)));
  hub_.run_client_work([self = shared_from_this(), seq] {
    Json health;
    try {
      health = self->hub_.api().health();
    } catch (const std::exception& e) {
      self->hub_.log(std::string("foxglove serverInfo: ") + e.what());
      net::post(self->ws_.get_executor(), [self] { self->finish({}, nullptr); });
      return;
    }
    Json info = Json::object();
    info["op"] = "serverInfo";
    info["name"] =
        "softarm " + health.value("version", std::string("dev")) + " (" + health.value("preset", std::string()) + ")";
    info["capabilities"] = Json::array({"clientPublish", "parameters", "parametersSubscribe", "time"});
    info["supportedEncodings"] = Json::array({foxglove::kMessageEncoding});
    info["metadata"] =
        Json{{"preset", health.value("preset", std::string())}, {"plant", health.value("plant", std::string())}};
    info["sessionId"] = session_id();
    auto text = std::make_shared<const std::string>(dump(info));
    net::post(self->ws_.get_executor(), [self, seq, text = std::move(text)]() mutable {
      self->informed_ = true;  // time messages follow serverInfo (the capability it announces)
      self->out_.fill_reply(seq, std::move(text));
    });
  });
  maybe_read();
}

void FoxgloveSession::maybe_read() {
  if (closed_ || !accepted_ || reading_ || !out_.may_read(paused_)) return;
  reading_ = true;
  ws_.async_read(buffer_, beast::bind_front_handler(&FoxgloveSession::on_read, shared_from_this()));
}

void FoxgloveSession::on_read(beast::error_code ec, std::size_t) {
  reading_ = false;
  if (ec) return finish(ec, "foxglove read");
  const std::string data = beast::buffers_to_string(buffer_.data());
  buffer_.consume(buffer_.size());
  try {
    if (ws_.got_text()) {
      handle_text(data);
    } else {
      handle_binary(data);
    }
  } catch (const std::exception& e) {  // a JSON value of an unexpected type
    status(kError, std::string("bad_request: ") + e.what());
  }
  maybe_read();
}

void FoxgloveSession::handle_text(std::string_view text) {
  Parsed<Json> parsed = parse_json(text);
  if (!parsed) return status(kError, error_text(parsed.error()));
  const Json& message = parsed.value();
  if (!message.is_object() || !message.contains("op") || !message["op"].is_string())
    return status(kError, "bad_request: a text message is a JSON object with an \"op\"");
  const std::string op = message["op"].get<std::string>();
  if (op == "subscribe") return subscribe(message);
  if (op == "unsubscribe") return unsubscribe(message);
  if (op == "advertise") return client_advertise(message);
  if (op == "unadvertise") return client_unadvertise(message);
  if (op == "getParameters") return get_parameters(message);
  if (op == "setParameters") return set_parameters(message);
  if (op == "subscribeParameterUpdates") return subscribe_parameters(message, true);
  if (op == "unsubscribeParameterUpdates") return subscribe_parameters(message, false);
  status(kError,
         "bad_request: unknown op \"" + op +
             "\" (this server has the capabilities clientPublish, parameters, parametersSubscribe, time)",
         request_id(message));
}

void FoxgloveSession::subscribe(const Json& message) {
  const auto list = message.find("subscriptions");
  if (list == message.end() || !list->is_array())
    return status(kError, "bad_request: subscribe needs \"subscriptions\"");
  for (const Json& entry : *list) {
    std::uint32_t id = 0;
    std::uint32_t channel = 0;
    if (!field_u32(entry, "id", id) || !field_u32(entry, "channelId", channel)) {
      status(kError, "bad_request: a subscription is {\"id\": uint32, \"channelId\": uint32}: " + entry.dump());
      continue;
    }
    if (channel < 1 || channel > static_cast<std::uint32_t>(foxglove::kChannelCount)) {
      status(kError,
             "unknown_channel: no channel " + std::to_string(channel) + " (subscription " + std::to_string(id) + ")");
      continue;
    }
    const int index = static_cast<int>(channel) - 1;
    if (subscriptions_.contains(id)) {
      status(kError, "bad_request: subscription id " + std::to_string(id) + " is in use");
      continue;
    }
    if (subscription_of(index)) {
      status(kWarning, "bad_request: channel " + std::to_string(channel) + " is already subscribed");
      continue;
    }
    subscriptions_[id] = index;
    if (index == foxglove::kScene) send_workspace(id);
  }
}

void FoxgloveSession::unsubscribe(const Json& message) {
  const auto list = message.find("subscriptionIds");
  if (list == message.end() || !list->is_array())
    return status(kError, "bad_request: unsubscribe needs \"subscriptionIds\"");
  for (const Json& entry : *list) {
    std::uint32_t id = 0;
    if (!as_u32(entry, id) || subscriptions_.erase(id) == 0)
      status(kWarning, "bad_request: no subscription " + entry.dump());
  }
}

// The workspace goes to a client when it subscribes to the scene (it does not change while the
// server runs); ordered with the events, so a newer arm scene cannot replace it.
void FoxgloveSession::send_workspace(std::uint32_t subscription) {
  hub_.run_client_work([self = shared_from_this(), subscription] {
    std::shared_ptr<const std::string> scene;
    try {
      scene = self->hub_.foxglove_workspace();
    } catch (const std::exception& e) {
      self->hub_.log(std::string("foxglove workspace: ") + e.what());
    }
    if (!scene) return;
    net::post(self->ws_.get_executor(), [self, subscription, scene = std::move(scene)]() mutable {
      const auto found = self->subscriptions_.find(subscription);
      if (self->closed_ || found == self->subscriptions_.end() || found->second != foxglove::kScene) return;
      self->push_data(WsOutbox::Kind::kEvent, 0, subscription, self->hub_.foxglove_stamp_ns(), std::move(scene));
    });
  });
}

void FoxgloveSession::client_advertise(const Json& message) {
  const auto list = message.find("channels");
  if (list == message.end() || !list->is_array()) return status(kError, "bad_request: advertise needs \"channels\"");
  for (const Json& entry : *list) {
    std::uint32_t id = 0;
    const bool has_id = field_u32(entry, "id", id);
    const std::string topic = entry.is_object() ? entry.value("topic", std::string()) : std::string();
    const std::string encoding = entry.is_object() ? entry.value("encoding", std::string()) : std::string();
    if (!has_id) {
      status(kError, "bad_request: a client channel needs a uint32 \"id\": " + entry.dump());
      continue;
    }
    if (topic != foxglove::kCmdTargetTopic || encoding != foxglove::kMessageEncoding) {
      status(kError, "bad_request: clients may publish only " + std::string(foxglove::kCmdTargetTopic) +
                         " with encoding json (channel " + std::to_string(id) + ": topic \"" + topic +
                         "\", encoding \"" + encoding + "\")");
      continue;
    }
    client_channels_[id] = topic;
  }
}

void FoxgloveSession::client_unadvertise(const Json& message) {
  const auto list = message.find("channelIds");
  if (list == message.end() || !list->is_array())
    return status(kError, "bad_request: unadvertise needs \"channelIds\"");
  for (const Json& entry : *list) {
    std::uint32_t id = 0;
    if (!as_u32(entry, id) || client_channels_.erase(id) == 0)
      status(kWarning, "bad_request: no client channel " + entry.dump());
  }
}

namespace {

// "parameterNames" (absent: []), and the unknown ones among them.
std::vector<std::string> parameter_names(const Json& message, std::vector<std::string>& unknown) {
  std::vector<std::string> names;
  const auto list = message.find("parameterNames");
  if (list == message.end() || !list->is_array()) return names;
  for (const Json& entry : *list) {
    if (!entry.is_string()) {
      unknown.push_back(entry.dump());
      continue;
    }
    const std::string name = entry.get<std::string>();
    if (known_parameter(name)) {
      names.push_back(name);
    } else {
      unknown.push_back(name);
    }
  }
  return names;
}

std::string unknown_parameters_text(const std::vector<std::string>& unknown) {
  return "bad_request: unknown parameter" + std::string(unknown.size() == 1 ? " " : "s ") + joined(unknown) +
         " (known: " + joined(foxglove_parameter_names()) + ")";
}

}  // namespace

void FoxgloveSession::get_parameters(const Json& message) {
  std::vector<std::string> unknown;
  std::vector<std::string> names = parameter_names(message, unknown);
  const Json id = request_id(message);
  if (!unknown.empty()) {
    status(kWarning, unknown_parameters_text(unknown), id);
  }
  const bool none = !unknown.empty() && names.empty();
  const std::uint64_t seq = out_.reserve_reply();
  hub_.run_client_work([self = shared_from_this(), seq, names = std::move(names), id, none] {
    Json answer = Json::object();
    answer["op"] = "parameterValues";
    try {
      answer["parameters"] = none ? Json::array() : foxglove_parameters(self->hub_.api().config(), names);
    } catch (const std::exception& e) {
      self->hub_.log(std::string("foxglove getParameters: ") + e.what());
      answer["parameters"] = Json::array();
    }
    if (!id.is_null()) answer["id"] = id;
    auto text = std::make_shared<const std::string>(dump(answer));
    net::post(self->ws_.get_executor(),
              [self, seq, text = std::move(text)]() mutable { self->out_.fill_reply(seq, std::move(text)); });
  });
}

// Gains through Api::put_gains and the estimator's settings through Api::put_estimator, as PUT
// /api/gains and PUT /api/estimator take them (the same parsers, the same checks). The gains
// are applied first; a refusal of one does not undo the other.
void FoxgloveSession::set_parameters(const Json& message) {
  const Json id = request_id(message);
  const auto list = message.find("parameters");
  if (list == message.end() || !list->is_array())
    return status(kError, "bad_request: setParameters needs \"parameters\"", id);
  Json gains = Json::object();
  Json estimator = Json::object();
  std::vector<std::string> names;
  std::vector<std::string> unknown;
  for (const Json& entry : *list) {
    const std::string name = entry.is_object() ? entry.value("name", std::string()) : std::string();
    if (!known_parameter(name)) {
      unknown.push_back(name.empty() ? entry.dump() : name);
      continue;
    }
    const Json value = entry.value("value", Json(nullptr));
    names.push_back(name);
    if (name.starts_with("gains.")) {
      gains[name.substr(6)] = value;
    } else {
      estimator[name] = value;
    }
  }
  if (!unknown.empty()) return status(kError, unknown_parameters_text(unknown), id);
  if (names.empty()) return status(kError, "bad_request: setParameters names no parameter", id);

  std::vector<std::string> gain_names;
  for (const auto& [gain, value] : gains.items()) gain_names.push_back("gains." + gain);
  std::vector<std::string> estimator_names;
  for (const auto& [field, value] : estimator.items()) estimator_names.push_back(field);
  const std::uint64_t status_seq = out_.reserve_reply();
  const std::uint64_t values_seq = out_.reserve_reply();
  enqueue_control([self = shared_from_this(), status_seq, values_seq, id, names, gains = std::move(gains),
                   estimator = std::move(estimator), gain_names, estimator_names]() mutable {
    // The lease as it is when the request's turn comes.
    if (const auto refusal = self->lease_refusal()) {
      Json s{{"op", "status"}, {"level", kError}, {"message", *refusal + " (setParameters " + joined(names) + ")"}};
      if (!id.is_null()) s["id"] = id;
      self->out_.fill_reply(status_seq, std::make_shared<const std::string>(dump(s)));
      self->out_.fill_reply(values_seq, nullptr);
      return self->control_done();
    }
    self->hub_.run_client_work([self, status_seq, values_seq, id, names, gains = std::move(gains),
                                estimator = std::move(estimator), gain_names, estimator_names]() mutable {
      Api& api = self->hub_.api();
      std::vector<std::string> refusals;
      Json values = Json::array();
      try {
        if (!gains.empty()) {
          Parsed<GainsRequest> request = parse_gains_request(gains);
          const ApiResult result = request ? api.put_gains(request.value()) : request.error();
          if (result.status >= 400) refusals.push_back(error_text(result, joined(gain_names)));
        }
        if (!estimator.empty()) {
          // PUT /api/estimator names the estimator; a set of rbfnn or a switch alone keeps it.
          if (!estimator.contains("estimator")) estimator["estimator"] = api.config()["estimator"];
          Parsed<EstimatorRequest> request = parse_estimator_request(estimator);
          const ApiResult result = request ? api.put_estimator(request.value()) : request.error();
          if (result.status >= 400) refusals.push_back(error_text(result, joined(estimator_names)));
        }
        if (!id.is_null()) values = foxglove_parameters(api.config(), names);
      } catch (const std::exception& e) {
        self->hub_.log(std::string("foxglove setParameters: ") + e.what());
        refusals.push_back(std::string("internal_error: ") + e.what());
      }
      std::shared_ptr<const std::string> status_text;
      if (!refusals.empty()) {
        Json s = Json::object();
        s["op"] = "status";
        s["level"] = kError;
        std::string text;
        for (const std::string& r : refusals) text += (text.empty() ? "" : "; ") + r;
        s["message"] = text;
        if (!id.is_null()) s["id"] = id;
        status_text = std::make_shared<const std::string>(dump(s));
      }
      std::shared_ptr<const std::string> values_text;
      if (!id.is_null()) {
        Json answer = Json::object();
        answer["op"] = "parameterValues";
        answer["parameters"] = std::move(values);
        answer["id"] = id;
        values_text = std::make_shared<const std::string>(dump(answer));
      }
      net::post(self->ws_.get_executor(), [self, status_seq, values_seq, status_text = std::move(status_text),
                                           values_text = std::move(values_text)]() mutable {
        self->out_.fill_reply(status_seq, std::move(status_text));
        self->out_.fill_reply(values_seq, std::move(values_text));
        self->control_done();
      });
    });
  });
}

void FoxgloveSession::subscribe_parameters(const Json& message, bool subscribe) {
  std::vector<std::string> unknown;
  std::vector<std::string> names = parameter_names(message, unknown);
  if (!unknown.empty()) status(kWarning, unknown_parameters_text(unknown));
  if (names.empty() && unknown.empty()) names = foxglove_parameter_names();  // [] means all
  for (const std::string& name : names) {
    if (subscribe) {
      parameter_subscriptions_.insert(name);
    } else {
      parameter_subscriptions_.erase(name);
    }
  }
}

void FoxgloveSession::handle_binary(std::string_view data) {
  if (data.empty() || static_cast<unsigned char>(data[0]) != kMessageDataOp)
    return status(kError, "bad_request: unknown binary opcode (clients send 0x01, message data)");
  if (data.size() < 5) return status(kError, "bad_request: message data needs a 4-byte channel id");
  const std::uint32_t channel = get_le32(data, 1);
  if (!client_channels_.contains(channel))
    return status(kError, "bad_request: client channel " + std::to_string(channel) + " is not advertised");
  publish_target(data.substr(5));
}

// A target as POST /api/target takes it ({"target_m":[x,y,z]} or {"path":...}), or a
// foxglove.Point3 / Vector3 {x,y,z}, a foxglove.Pose {position} or a PoseInFrame {pose}.
void FoxgloveSession::publish_target(std::string_view payload) {
  Parsed<Json> parsed = parse_json(payload);
  if (!parsed) return status(kError, error_text(parsed.error(), std::string(foxglove::kCmdTargetTopic)));
  const Json& body = parsed.value();
  Json request = body;
  if (body.is_object() && !body.contains("target_m") && !body.contains("path")) {
    const Json* point = &body;
    if (body.contains("pose") && body["pose"].is_object()) point = &body["pose"];
    if (point->contains("position") && (*point)["position"].is_object()) point = &(*point)["position"];
    if (point->contains("x") && point->contains("y") && point->contains("z")) {
      request = Json::object();
      request["target_m"] = Json::array({(*point)["x"], (*point)["y"], (*point)["z"]});
    } else {
      return status(kError, "bad_request: " + std::string(foxglove::kCmdTargetTopic) +
                                " takes {\"target_m\":[x,y,z]}, a foxglove.Point3 or Vector3 {x,y,z}, a foxglove.Pose "
                                "or a foxglove.PoseInFrame");
    }
  }
  Parsed<TargetRequest> target = parse_target_request(request);
  if (!target) return status(kError, error_text(target.error(), std::string(foxglove::kCmdTargetTopic)));
  const std::uint64_t seq = out_.reserve_reply();
  enqueue_control([self = shared_from_this(), seq, request = std::move(target.value())] {
    if (const auto refusal = self->lease_refusal()) {
      const Json s{{"op", "status"},
                   {"level", kError},
                   {"message", *refusal + " (" + std::string(foxglove::kCmdTargetTopic) + ")"}};
      self->out_.fill_reply(seq, std::make_shared<const std::string>(dump(s)));
      return self->control_done();
    }
    self->hub_.run_client_work([self, seq, request] {
      ApiResult result;
      try {
        result = self->hub_.api().post_target(request);
      } catch (const std::exception& e) {
        self->hub_.log(std::string("foxglove target: ") + e.what());
        result = api_error(500, "internal_error", e.what());
      }
      std::shared_ptr<const std::string> text;  // none when it is taken
      if (result.status >= 400) {
        Json s = Json::object();
        s["op"] = "status";
        s["level"] = kError;
        s["message"] = error_text(result, std::string(foxglove::kCmdTargetTopic));
        text = std::make_shared<const std::string>(dump(s));
      }
      net::post(self->ws_.get_executor(), [self, seq, text = std::move(text)]() mutable {
        self->out_.fill_reply(seq, std::move(text));
        self->control_done();
      });
    });
  });
}

void FoxgloveSession::enqueue_control(std::function<void()> job) {
  control_waiting_.push_back(std::move(job));
  pump_control();
}

void FoxgloveSession::pump_control() {
  if (closed_ || control_busy_ || control_waiting_.empty()) return;
  const auto now = std::chrono::steady_clock::now();
  if (now < next_control_) {
    if (control_timer_armed_) return;
    control_timer_armed_ = true;
    control_timer_.expires_at(next_control_);
    control_timer_.async_wait([self = shared_from_this()](beast::error_code ec) {
      self->control_timer_armed_ = false;
      if (!ec) self->pump_control();
    });
    return;
  }
  control_busy_ = true;
  next_control_ = now + std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                            std::chrono::duration<double>(1.0 / hub_.options().state_rate_hz));
  std::function<void()> job = std::move(control_waiting_.front());
  control_waiting_.pop_front();
  job();
}

void FoxgloveSession::control_done() {
  control_busy_ = false;
  pump_control();
}

std::optional<std::string> FoxgloveSession::lease_refusal() const {
  const auto holder = hub_.lease_blocker(id_, lease_key_);
  if (!holder) return std::nullopt;
  return error_text(lease_held_error(*holder));
}

void FoxgloveSession::status(int level, const std::string& message, const Json& id) {
  Json s = Json::object();
  s["op"] = "status";
  s["level"] = level;
  s["message"] = message;
  if (!id.is_null()) s["id"] = id;
  reply(s);
}

void FoxgloveSession::reply(const Json& message) {
  out_.fill_reply(out_.reserve_reply(), std::make_shared<const std::string>(dump(message)));
}

void FoxgloveSession::push_data(WsOutbox::Kind kind, int slot, std::uint32_t subscription, std::uint64_t stamp_ns,
                                std::shared_ptr<const std::string> payload) {
  WsOutbox::Message m;
  m.payload = std::move(payload);
  m.kind = kind;
  m.slot = slot;
  m.binary = true;
  m.head[0] = kMessageDataOp;
  put_le(subscription, 4, m.head.data() + 1);
  put_le(stamp_ns, 8, m.head.data() + 5);
  m.head_bytes = 13;
  out_.push(std::move(m));
}

std::optional<std::uint32_t> FoxgloveSession::subscription_of(int channel) const {
  for (const auto& [id, c] : subscriptions_)
    if (c == channel) return id;
  return std::nullopt;
}

void FoxgloveSession::finish(beast::error_code ec, const char* what) {
  if (ec && what) hub_.fail(ec, what);
  if (closed_) return;
  closed_ = true;
  out_.close();
  control_timer_.cancel();
  control_waiting_.clear();
  hub_.remove_foxglove(id_);
  beast::get_lowest_layer(ws_).close();
}

}  // namespace softarm::server
