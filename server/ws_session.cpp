#include "server/ws_session.hpp"

#include <boost/asio/post.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http/field.hpp>
#include <boost/beast/websocket.hpp>

#include <chrono>
#include <exception>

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

Json ack(const Json& id, const char* request, const Json& result) {
  Json reply = Json::object();
  reply["type"] = "ack";
  reply["id"] = id;
  reply["request"] = request;
  if (result.is_object() && !result.empty()) reply["result"] = result;
  return reply;
}

Json error(const Json& id, const Json& request, const ApiResult& result) {
  Json reply = Json::object();
  reply["type"] = "error";
  reply["id"] = id;
  reply["request"] = request;
  const auto found = result.body.find("error");
  reply["error"] = found != result.body.end() ? *found : result.body;
  return reply;
}

Json answer(const Json& id, const char* request, const ApiResult& result) {
  return result.status >= 400 ? error(id, request, result) : ack(id, request, result.body);
}

WsOutbox::Message text_message(std::shared_ptr<const std::string> text, WsOutbox::Kind kind, bool urgent = false) {
  WsOutbox::Message message;
  message.payload = std::move(text);
  message.kind = kind;
  message.urgent = urgent;
  return message;
}

}  // namespace

WsSession::WsSession(Hub& hub, tcp::socket&& socket, ConnectionSlot slot)
    : hub_(hub),
      ws_(std::move(socket)),
      slot_(std::move(slot)),
      id_(hub.next_client_id()),
      name_("client-" + std::to_string(id_)),
      out_(hub, ws_, name_, {&hub.states_sent, &hub.states_replaced, &hub.dropped_stalled, &hub.dropped_overflow},
           {[this](beast::error_code ec, const char* what) { finish(ec, what); },
            [this] {
              if (paused_) maybe_read();
            }}),
      lease_timer_(ws_.get_executor()) {}

WsSession::~WsSession() {
  hub_.remove_ws(id_);
  hub_.ws_closed();
}

void WsSession::run(const HttpRequest& req) {
  out_.set_owner(weak_from_this());
  WsOutbox::prepare(ws_, hub_);
  ws_.async_accept(req, beast::bind_front_handler(&WsSession::on_accept, shared_from_this()));
}

void WsSession::offer_state(std::shared_ptr<const std::string> message) {
  net::post(ws_.get_executor(), [self = shared_from_this(), message = std::move(message)]() mutable {
    self->out_.push(text_message(std::move(message), WsOutbox::Kind::kLatest));
  });
}

void WsSession::offer_event(std::shared_ptr<const std::string> message) {
  net::post(ws_.get_executor(), [self = shared_from_this(), message = std::move(message)]() mutable {
    self->out_.push(text_message(std::move(message), WsOutbox::Kind::kEvent));
  });
}

void WsSession::close() {
  net::post(ws_.get_executor(), [self = shared_from_this()] { self->finish({}, nullptr); });
}

// The hello takes the first answer's place; config() takes App's lock, so it is built on the
// client lane. Messages are read meanwhile (an e-stop must not wait for the hello); their
// answers follow it.
void WsSession::on_accept(beast::error_code ec) {
  if (ec) return finish(ec, "websocket accept");
  accepted_ = true;
  const std::uint64_t seq = out_.reserve_reply();
  hub_.run_client_work([self = shared_from_this(), seq] {
    Json config;
    Json state;
    try {
      config = self->hub_.api().config();
      state = self->hub_.api().state();
    } catch (const std::exception& e) {
      self->hub_.log(std::string("websocket hello: ") + e.what());
      net::post(self->ws_.get_executor(), [self] { self->finish({}, nullptr); });
      return;
    }
    net::post(self->ws_.get_executor(), [self, seq, config = std::move(config), state = std::move(state)]() mutable {
      self->on_hello(seq, std::move(config), std::move(state));
    });
  });
  maybe_read();
}

void WsSession::on_hello(std::uint64_t seq, Json config, Json state) {
  if (closed_) return;
  // Registered first, then the lease read: a client that has its hello has every broadcast
  // (lease changes included) from then on. What is broadcast meanwhile is posted to this strand,
  // so it is queued after the hello.
  hub_.add_ws(id_, weak_from_this());
  Json hello = Json::object();
  hello["type"] = "hello";
  hello["client"] = name_;
  hello["config"] = std::move(config);
  hello["state"] = std::move(state);
  Json lease = Json::object();
  lease["holder"] = hub_.lease_holder_json();
  lease["timeout_s"] = std::chrono::duration<double>(hub_.options().lease_timeout).count();
  hello["lease"] = std::move(lease);
  out_.fill_reply(seq, std::make_shared<const std::string>(dump(hello)));
}

void WsSession::maybe_read() {
  if (closed_ || !accepted_ || reading_ || !out_.may_read(paused_)) return;
  reading_ = true;
  ws_.async_read(buffer_, beast::bind_front_handler(&WsSession::on_read, shared_from_this()));
}

void WsSession::on_read(beast::error_code ec, std::size_t) {
  reading_ = false;
  if (ec) return finish(ec, "websocket read");
  if (holds_lease_) arm_lease_timer();  // any message keeps the lease
  const std::string text = beast::buffers_to_string(buffer_.data());
  buffer_.consume(buffer_.size());
  if (ws_.got_text()) {
    handle(text);
  } else {
    reply(error(nullptr, nullptr, api_error(400, "bad_request", "send JSON in text messages")));
  }
  maybe_read();
}

void WsSession::handle(std::string_view text) {
  Parsed<Json> json = parse_json(text);
  if (!json) return reply(error(nullptr, nullptr, json.error()));
  const Json id = client_message_id(json.value());
  Parsed<ClientMessage> parsed = parse_client_message(json.value());
  if (!parsed) {
    const auto type = json.value().is_object() ? json.value().find("type") : json.value().end();
    const Json request =
        json.value().is_object() && type != json.value().end() && type->is_string() ? *type : Json(nullptr);
    return reply(error(id, request, parsed.error()));
  }
  const ClientMessage& message = parsed.value();
  const char* request = to_string(message.type);
  switch (message.type) {
    case ClientMessageType::kEstop: return handle_estop(message.id);
    case ClientMessageType::kPing: return reply(ack(message.id, request, Json::object()));
    case ClientMessageType::kAcquire: {
      const Lease::Outcome outcome = hub_.acquire_lease(id_, name_);
      if (outcome.granted) {
        holds_lease_ = true;
        arm_lease_timer();
      }
      Json lease = Json::object();
      lease["type"] = "lease";
      lease["id"] = message.id;
      lease["granted"] = outcome.granted;
      lease["holder"] = outcome.holder;
      if (outcome.granted) lease["key"] = outcome.key;
      lease["timeout_s"] = std::chrono::duration<double>(hub_.options().lease_timeout).count();
      return reply(lease);
    }
    case ClientMessageType::kRelease:
      if (holds_lease_) {
        holds_lease_ = false;
        lease_timer_.cancel();
        hub_.release_lease(id_);
      }
      return reply(ack(message.id, request, Json::object()));
    case ClientMessageType::kTarget:
    case ClientMessageType::kEstimator:
      if (const auto holder = hub_.lease_blocker(id_))
        return reply(error(message.id, request, lease_held_error(*holder)));
      return run_api(message);
  }
}

// The e-stop lane: Api::post_estop() is lock-free and wait-free; its ack jumps the queue.
void WsSession::handle_estop(const Json& id) {
  ApiResult result;
  try {
    result = hub_.api().post_estop();
  } catch (const std::exception& e) {
    hub_.log(std::string("websocket estop: ") + e.what());
    result = api_error(500, "internal_error", e.what());
  }
  out_.push(text_message(std::make_shared<const std::string>(dump(answer(id, "estop", result))), WsOutbox::Kind::kReply,
                         true));
}

void WsSession::run_api(const ClientMessage& message) {
  const std::uint64_t seq = out_.reserve_reply();
  hub_.run_client_work([self = shared_from_this(), seq, message] {
    const char* request = to_string(message.type);
    ApiResult result;
    try {
      result = message.type == ClientMessageType::kTarget ? self->hub_.api().post_target(message.target)
                                                          : self->hub_.api().put_estimator(message.estimator);
    } catch (const std::exception& e) {
      self->hub_.log(std::string("websocket ") + request + ": " + e.what());
      result = api_error(500, "internal_error", e.what());
    }
    auto text = std::make_shared<const std::string>(dump(answer(message.id, request, result)));
    net::post(self->ws_.get_executor(),
              [self, seq, text = std::move(text)]() mutable { self->out_.fill_reply(seq, std::move(text)); });
  });
}

void WsSession::reply(const Json& message) {
  out_.fill_reply(out_.reserve_reply(), std::make_shared<const std::string>(dump(message)));
}

void WsSession::arm_lease_timer() {
  lease_timer_.expires_after(hub_.options().lease_timeout);
  lease_timer_.async_wait(
      beast::bind_front_handler(&WsSession::on_lease_timeout, shared_from_this(), ++lease_generation_));
}

void WsSession::on_lease_timeout(std::uint64_t generation, beast::error_code ec) {
  if (ec || closed_ || !holds_lease_ || generation != lease_generation_) return;
  holds_lease_ = false;
  hub_.release_lease(id_);
}

void WsSession::finish(beast::error_code ec, const char* what) {
  if (ec && what) hub_.fail(ec, what);
  if (closed_) return;
  closed_ = true;
  out_.close();
  lease_timer_.cancel();
  hub_.remove_ws(id_);
  if (holds_lease_) {
    holds_lease_ = false;
    hub_.release_lease(id_);
  }
  beast::get_lowest_layer(ws_).close();
}

}  // namespace softarm::server
