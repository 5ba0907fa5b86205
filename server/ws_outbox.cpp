#include "server/ws_outbox.hpp"

#include <boost/asio/buffer.hpp>
#include <boost/beast/core/bind_handler.hpp>
#include <boost/beast/http/field.hpp>
#include <boost/beast/websocket.hpp>

#include <chrono>

#include "server/http_hub.hpp"
#include "server/version.hpp"

namespace softarm::server {

namespace beast = boost::beast;
namespace net = boost::asio;
namespace http = beast::http;
namespace websocket = beast::websocket;
using namespace std::chrono_literals;

namespace {

constexpr auto kHandshakeTimeout = 10s;
constexpr auto kIdleTimeout = 30s;  // pinged at half; no answer: closed

}  // namespace

void WsOutbox::prepare(Stream& ws, const Hub& hub, std::string_view subprotocol) {
  beast::get_lowest_layer(ws).expires_never();  // the websocket timeouts below take over
  if (hub.options().ws_send_buffer_bytes > 0) {
    beast::error_code ignored;
    beast::get_lowest_layer(ws).socket().set_option(
        net::socket_base::send_buffer_size(hub.options().ws_send_buffer_bytes), ignored);
  }
  websocket::stream_base::timeout timeouts{};
  timeouts.handshake_timeout = kHandshakeTimeout;
  timeouts.idle_timeout = kIdleTimeout;
  timeouts.keep_alive_pings = true;
  ws.set_option(timeouts);
  ws.set_option(websocket::stream_base::decorator([protocol = std::string(subprotocol)](websocket::response_type& res) {
    res.set(http::field::server, kServerName);
    if (!protocol.empty()) res.set(http::field::sec_websocket_protocol, protocol);
  }));
  ws.read_message_max(hub.options().ws_message_limit);
}

bool WsOutbox::may_read(bool& paused) {
  if (outstanding_replies() >= hub_.options().ws_reply_limit) {
    if (!paused) hub_.ws_read_pauses.fetch_add(1, std::memory_order_relaxed);
    paused = true;
    return false;
  }
  paused = false;
  return true;
}

WsOutbox::WsOutbox(Hub& hub, Stream& ws, const std::string& name, Counters counters, Hooks hooks)
    : hub_(hub), ws_(ws), name_(name), counters_(counters), hooks_(std::move(hooks)), stall_timer_(ws.get_executor()) {}

void WsOutbox::push(Message message) {
  if (closed_) return;
  switch (message.kind) {
    case Kind::kLatest:
      for (Message& entry : queue_) {
        if (entry.kind == Kind::kLatest && entry.slot == message.slot) {
          entry = std::move(message);
          counters_.latest_replaced->fetch_add(1, std::memory_order_relaxed);
          return;
        }
      }
      queue_.push_back(std::move(message));
      break;
    case Kind::kEvent:
      if (events_queued_ >= hub_.options().ws_queue_limit) {
        return drop("more than " + std::to_string(hub_.options().ws_queue_limit) + " events waiting",
                    counters_.dropped_overflow);
      }
      queue_.push_back(std::move(message));
      ++events_queued_;
      break;
    case Kind::kReply:
      ++replies_queued_;
      if (message.urgent) {
        queue_.insert(queue_.begin() + static_cast<std::ptrdiff_t>(urgent_queued_), std::move(message));
        ++urgent_queued_;
      } else {
        queue_.push_back(std::move(message));
      }
      break;
  }
  if (!writing_) do_write();
}

std::uint64_t WsOutbox::reserve_reply() {
  pending_.push_back(nullptr);
  return pending_first_ + pending_.size() - 1;
}

void WsOutbox::fill_reply(std::uint64_t seq, std::shared_ptr<const std::string> text) {
  if (closed_ || seq < pending_first_ || seq - pending_first_ >= pending_.size()) return;
  static const auto kNothing = std::make_shared<const std::string>();
  pending_[seq - pending_first_] = text ? std::move(text) : kNothing;
  bool answered_nothing = false;
  while (!pending_.empty() && pending_.front()) {
    std::shared_ptr<const std::string> ready = std::move(pending_.front());
    pending_.pop_front();
    ++pending_first_;
    if (ready->empty()) {
      answered_nothing = true;
      continue;
    }
    Message reply;
    reply.payload = std::move(ready);
    reply.kind = Kind::kReply;
    push(std::move(reply));
    if (closed_) return;
  }
  if (answered_nothing && hooks_.reply_written) hooks_.reply_written();
}

std::size_t WsOutbox::outstanding_replies() const {
  return pending_.size() + replies_queued_ + (writing_ && in_flight_.kind == Kind::kReply ? 1 : 0);
}

void WsOutbox::close() {
  if (closed_) return;
  closed_ = true;
  stall_timer_.cancel();
  queue_.clear();
  pending_.clear();
}

void WsOutbox::do_write() {
  if (closed_ || queue_.empty()) return;
  const std::shared_ptr<void> owner = owner_.lock();
  if (!owner) return;
  in_flight_ = std::move(queue_.front());
  queue_.pop_front();
  if (in_flight_.urgent) --urgent_queued_;
  if (in_flight_.kind == Kind::kEvent) --events_queued_;
  if (in_flight_.kind == Kind::kReply) --replies_queued_;
  writing_ = true;
  ++write_generation_;
  stall_timer_.expires_after(hub_.options().ws_stall_timeout);
  stall_timer_.async_wait(
      [this, owner, generation = write_generation_](beast::error_code ec) { on_stall(generation, ec); });
  ws_.binary(in_flight_.binary);
  const std::array<net::const_buffer, 2> buffers{net::buffer(in_flight_.head.data(), in_flight_.head_bytes),
                                                 net::buffer(*in_flight_.payload)};
  ws_.async_write(buffers, [this, owner](beast::error_code ec, std::size_t bytes) { on_write(ec, bytes); });
}

void WsOutbox::on_write(beast::error_code ec, std::size_t) {
  writing_ = false;
  stall_timer_.cancel();
  if (closed_) return;
  if (ec) return hooks_.fail(ec, "websocket write");
  if (in_flight_.kind == Kind::kLatest) counters_.latest_sent->fetch_add(1, std::memory_order_relaxed);
  const bool was_reply = in_flight_.kind == Kind::kReply;
  in_flight_ = {};
  do_write();
  if (was_reply && hooks_.reply_written) hooks_.reply_written();
}

void WsOutbox::on_stall(std::uint64_t generation, beast::error_code ec) {
  if (ec || closed_ || !writing_ || generation != write_generation_) return;
  drop("not reading for " + std::to_string(hub_.options().ws_stall_timeout.count()) + " ms", counters_.dropped_stalled);
}

void WsOutbox::drop(const std::string& why, std::atomic<std::uint64_t>* counter) {
  counter->fetch_add(1, std::memory_order_relaxed);
  hub_.log(name_ + " dropped: " + why);
  hooks_.fail({}, nullptr);
}

}  // namespace softarm::server
