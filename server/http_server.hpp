// HTTP/1.1 + WebSocket front end of `softarm serve` (SPEC §5), Boost.Beast on one port.
//
// Threads: `threads` network threads run every socket (one strand per connection); Api calls of
// HTTP requests run on `worker_threads` workers and sample exports on up to `max_downloads`
// threads of their own, so a slow plot, database query or download never holds up a WebSocket.
// WebSocket client messages (target, estimator) and Api::state() / Api::config() are called on
// the network threads: they must be quick.
//
// State streaming: one timer serialises Api::state() once per tick (state_rate_hz) into a shared
// string offered to every client. Each client has a bounded queue: at most one unsent state (a
// newer one replaces it), plus up to ws_queue_limit ordered messages (hello, replies, events;
// overflow drops the client). A client whose write stays in flight for ws_stall_timeout (it
// stopped reading) is dropped; nobody else waits for it.
//
// Access: every route under /api except GET /api/health, and /ws and /metrics, needs the token
// (Authorization: Bearer, cookie softarm_token, or ?token= on /ws; GET /?token= sets the
// cookie). WebSocket upgrades and POST/PUT/DELETE requests carrying an Origin that is not this
// server's own get 403. One operator: a WebSocket client that acquired the lease controls; while
// it does, control requests from everyone else get 409 lease_held (POST /api/estop never does).
#pragma once

#include <boost/asio/ip/tcp.hpp>

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "server/api.hpp"

namespace softarm::server {

struct HttpServerOptions {
  std::string address = "127.0.0.1";          // IP literal to listen on
  std::uint16_t port = 8080;                  // 0: any free port (start() returns it)
  std::string token;                          // required; generate_token() makes one
  std::filesystem::path web_root;             // static files (the dashboard); empty: none
  double state_rate_hz = 50.0;                // WebSocket state messages per second, (0, 1000]
  std::size_t body_limit = 64 * 1024;         // bytes of a request body; larger: 413
  std::size_t ws_queue_limit = 8;             // ordered messages waiting per client; more: dropped
  std::chrono::milliseconds ws_stall_timeout{2000};  // a write in flight this long: dropped
  std::chrono::milliseconds lease_timeout{5000};     // holder silent this long: lease ends
  int threads = 1;                            // network threads (1-2 is plenty)
  int worker_threads = 2;                     // threads running the Api calls of HTTP requests
  std::size_t max_downloads = 4;              // concurrent sample exports; more: 503
  std::size_t max_connections = 256;          // open sockets (HTTP + WebSocket); more: closed
  std::size_t max_ws_clients = 64;            // WebSocket clients; more: 503
  std::size_t ws_message_limit = 16 * 1024;   // bytes of one client message
  int ws_send_buffer_bytes = 64 * 1024;       // SO_SNDBUF of WebSocket sockets (0: system's);
                                              // small, so a client that stops reading stalls
                                              // our write soon instead of filling megabytes
  std::chrono::milliseconds http_timeout{30000};  // idle keep-alive, slow request, slow write
  std::vector<std::string> extra_origins;     // more Origins to accept ("http://host:port")
  std::function<void(std::string_view line)> log;  // one line per notable error; null: stderr
};

struct HttpServerStats {
  std::size_t connections = 0;                // open sockets
  std::size_t ws_clients = 0;
  std::uint64_t http_requests = 0;
  std::uint64_t ws_states_sent = 0;           // state messages written, over all clients
  std::uint64_t ws_states_replaced = 0;       // unsent states a newer one replaced
  std::uint64_t ws_dropped_stalled = 0;       // clients dropped for not reading
  std::uint64_t ws_dropped_overflow = 0;      // clients dropped for a full queue
  bool lease_held = false;
};

class HttpServer {
 public:
  using Options = HttpServerOptions;

  // Registers a callback with api.on_event (events are broadcast to every WebSocket client); it
  // stays safe to call after this server is gone (it then does nothing). Throws
  // std::invalid_argument for bad options (no token, rate out of range, ...).
  HttpServer(Api& api, Options options);
  ~HttpServer();  // stop()
  HttpServer(const HttpServer&) = delete;
  HttpServer& operator=(const HttpServer&) = delete;

  // Binds, listens and starts the threads; returns the bound endpoint (the real port when
  // options.port was 0). Throws boost::system::system_error if it cannot bind.
  boost::asio::ip::tcp::endpoint start();
  // Closes the listener and every connection, joins every thread. Idempotent.
  void stop();

  HttpServerStats stats() const;
  // Prometheus text of the transport (clients, dropped frames, ...); /metrics appends it to
  // Api::metrics_text().
  std::string metrics_text() const;
  // "http://127.0.0.1:PORT/?token=T" (after start()): what `softarm serve` prints.
  std::string dashboard_url() const;

 private:
  class Impl;
  std::unique_ptr<Impl> impl_;
};

// 32 hex digits from std::random_device.
std::string generate_token();

// "127.0.0.1:8080", "[::1]:8080", "localhost:8080" (as 127.0.0.1) → address and port.
std::optional<std::pair<std::string, std::uint16_t>> parse_listen_address(std::string_view text);

}  // namespace softarm::server
