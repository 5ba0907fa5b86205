// One WebSocket client of the transport (server/http_server.hpp). Everything but offer_* and
// close runs on its strand.
//
// Client messages are read one at a time. An "estop" calls Api::post_estop() at once, here, and
// its ack goes out ahead of everything queued. Pings and lease requests are answered here;
// "target" and "estimator" (App methods that take App's locks) run on the Hub's client lane and
// their answers come back to this strand. Answers leave in the order of their requests (the
// e-stop's excepted). While ws_reply_limit answers are outstanding (waiting for the lane or for
// the socket), the next message is not read: a client that pipelines more than that is slowed
// down by TCP, not dropped. Events have their own ws_queue_limit on top, so the answers can
// never push them out; only a client that stops reading altogether loses its connection.
#pragma once

#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/beast/core/flat_buffer.hpp>
#include <boost/beast/core/tcp_stream.hpp>
#include <boost/beast/websocket/stream.hpp>

#include <cstdint>
#include <memory>
#include <string>
#include <string_view>

#include "server/http_hub.hpp"
#include "server/ws_outbox.hpp"

namespace softarm::server {

struct ClientMessage;

class WsSession : public std::enable_shared_from_this<WsSession> {
 public:
  WsSession(Hub& hub, boost::asio::ip::tcp::socket&& socket, ConnectionSlot slot);
  ~WsSession();
  WsSession(const WsSession&) = delete;
  WsSession& operator=(const WsSession&) = delete;

  // The ws slot (Hub::try_open_ws) is taken; on the connection's strand.
  void run(const HttpRequest& req);
  // From any thread: the newest state replaces an unsent one.
  void offer_state(std::shared_ptr<const std::string> message);
  // From any thread: kept in order; more than ws_queue_limit waiting drops the client.
  void offer_event(std::shared_ptr<const std::string> message);
  void close();

 private:
  void on_accept(boost::beast::error_code ec);
  void on_hello(std::uint64_t seq, Json config, Json state);
  void maybe_read();
  void on_read(boost::beast::error_code ec, std::size_t);
  void handle(std::string_view text);
  void handle_estop(const Json& id);
  void run_api(const ClientMessage& message);

  void reply(const Json& message);  // an answer in its place (WsOutbox::reserve_reply)
  void arm_lease_timer();
  void on_lease_timeout(std::uint64_t generation, boost::beast::error_code ec);
  // Once: leave the registry, give up the lease, close the socket (pending operations end
  // with operation_aborted). A client that is dropped gets no close frame: it is not reading.
  void finish(boost::beast::error_code ec, const char* what);

  Hub& hub_;
  boost::beast::websocket::stream<boost::beast::tcp_stream> ws_;
  ConnectionSlot slot_;
  const std::uint64_t id_;
  const std::string name_;
  boost::beast::flat_buffer buffer_;
  bool accepted_ = false;
  bool reading_ = false;
  bool paused_ = false;  // not reading: too many replies out
  WsOutbox out_;         // one state slot, ws_queue_limit events, ws_reply_limit replies
  bool closed_ = false;
  bool holds_lease_ = false;
  std::uint64_t lease_generation_ = 0;
  boost::asio::steady_timer lease_timer_;
};

}  // namespace softarm::server
