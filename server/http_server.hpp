// HTTP/1.1 + WebSocket front end of `softarm serve` (SPEC §5), Boost.Beast on one port.
//
// Files: http_server.cpp (this face), http_hub.* (listener, threads, pools, limits, lease,
// WebSocket registry), http_session.* (one HTTP connection), ws_session.* (one WebSocket
// client), http_routes.* (the route table), http_util.* (pure helpers).
//
// Threads: `threads` network threads run every socket (one strand per connection). The e-stop
// (POST /api/estop and the WebSocket "estop" message) calls Api::post_estop() right there, as
// soon as the request is read and its token and Origin checked: it never waits on a pool, a lock
// or the database. Every other Api call runs off the network threads: those of HTTP requests on
// `worker_threads` workers, sample exports on up to `max_downloads` threads of their own (both
// at `worker_nice` above the process's priority, so CPU-bound plot renders cannot starve the
// network threads), WebSocket client messages and hellos on `ws_worker_threads` threads of their
// own; the reply is posted back to the connection's strand. Api::state() is called on the network
// threads (the state stream) and must not wait on the loop: it takes only the readers' own mutex
// around the loop's triple buffer (which has one consumer), a lock the loop never takes.
//
// State streaming: one timer serialises Api::state() once per tick (state_rate_hz) into a shared
// string offered to every client. Each client has a bounded queue: at most one unsent state (a
// newer one replaces it), up to ws_queue_limit events (overflow drops the client: it is not
// reading) and up to ws_reply_limit replies. Replies keep the order of their requests; a client
// with ws_reply_limit replies outstanding is not read until they drain (backpressure, never a
// drop), except that the e-stop's ack goes out at once. A client whose write stays in flight for
// ws_stall_timeout (it stopped reading) is dropped; nobody else waits for it.
//
// Connections (ConnectionLimits in http_hub.hpp): a socket that has not sent a complete request
// head within http_head_timeout is closed, and when a new connection would break max_connections,
// max_idle_connections or the per-peer limits, the oldest connection still waiting for a request
// head is evicted to make room. Idle sockets therefore never lock out an operator or an e-stop:
// a client that sends its request at once always gets in.
//
// Access: every route under /api except GET /api/health, and /ws and /metrics, needs the token
// (Authorization: Bearer, cookie softarm_token, or ?token= on /ws; GET /?token= sets the
// cookie). A request with a body but no token in its head is refused before the body is read.
// Every request whose Host header does not name this server gets 421 (DNS rebinding): loopback
// names and literals when listening on loopback or on every address, any address literal when
// listening on every address, the listen address, and allowed_hosts. WebSocket upgrades and
// POST/PUT/DELETE requests carrying an Origin that is not this server's own get 403. One
// operator: a WebSocket client that acquired the lease controls; while it does, control requests
// from everyone else get 409 lease_held (the e-stop never does). Static files get a
// Content-Security-Policy (own files, own /ws, blob:/data: images) and frame-ancestors 'none' /
// X-Frame-Options: DENY; no symlink leads out of the web root.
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

class Hub;

struct HttpServerOptions {
  std::string address = "127.0.0.1";                  // IP literal to listen on
  std::uint16_t port = 8080;                          // 0: any free port (start() returns it)
  std::string token;                                  // required; generate_token() makes one
  std::filesystem::path web_root;                     // static files (the dashboard); empty: none
  double state_rate_hz = 50.0;                        // WebSocket state messages per second, (0, 1000]
  std::size_t body_limit = 64 * 1024;                 // bytes of a request body; larger: 413
  std::size_t ws_queue_limit = 8;                     // events waiting per client; more: dropped
  std::size_t ws_reply_limit = 16;                    // replies outstanding per client; more: not read
  std::chrono::milliseconds ws_stall_timeout{2000};   // a write in flight this long: dropped
  std::chrono::milliseconds lease_timeout{5000};      // holder silent this long: lease ends
  int threads = 2;                                    // network threads: one answers while one is busy
  int worker_threads = 2;                             // threads running the Api calls of HTTP requests
  int ws_worker_threads = 1;                          // threads running WebSocket client messages
  int worker_nice = 10;                               // nice increment of the worker and export threads
  std::size_t max_downloads = 4;                      // concurrent sample exports; more: 503
  std::size_t max_connections = 256;                  // open sockets (HTTP + WebSocket); then evict/close
  std::size_t max_connections_per_peer = 128;         // open sockets from one address; then evict/close
  std::size_t max_idle_connections = 192;             // sockets waiting for a request head; more: evict
  std::size_t max_idle_per_peer = 32;                 // the same from one address; more: evict
  std::size_t max_ws_clients = 64;                    // WebSocket clients; more: 503
  std::size_t ws_message_limit = 16 * 1024;           // bytes of one client message
  int ws_send_buffer_bytes = 64 * 1024;               // SO_SNDBUF of WebSocket sockets (0: system's);
                                                      // small, so a client that stops reading stalls
                                                      // our write soon instead of filling megabytes
  std::chrono::milliseconds http_timeout{30000};      // slow body, slow write
  std::chrono::milliseconds http_head_timeout{5000};  // connect (or last answer) to a whole head
  std::vector<std::string> extra_origins;             // more Origins to accept ("http://host:port")
  std::vector<std::string> allowed_hosts;             // more Host names to accept ("lab-pc", "lab-pc.example")
  std::function<void(std::string_view line)> log;     // one line per notable error; null: stderr
};

struct HttpServerStats {
  std::size_t connections = 0;            // open sockets
  std::size_t idle_connections = 0;       // of which waiting for a request head
  std::uint64_t connections_evicted = 0;  // idle sockets closed to make room
  std::uint64_t connections_refused = 0;  // closed at accept: every slot busy
  std::uint64_t head_timeouts = 0;        // closed for no complete head in time
  std::size_t ws_clients = 0;
  std::uint64_t http_requests = 0;
  std::uint64_t ws_states_sent = 0;             // state messages written, over all clients
  std::uint64_t ws_states_replaced = 0;         // unsent states a newer one replaced
  std::uint64_t ws_dropped_stalled = 0;         // clients dropped for not reading
  std::uint64_t ws_dropped_overflow = 0;        // clients dropped for a full event queue
  std::uint64_t ws_read_pauses = 0;             // reads held back for a client's full reply queue
  std::uint64_t foxglove_sent = 0;              // Foxglove newest-wins messages written
  std::uint64_t foxglove_replaced = 0;          // of those, unsent ones a newer one replaced
  std::uint64_t foxglove_dropped_stalled = 0;   // Foxglove clients dropped for not reading
  std::uint64_t foxglove_dropped_overflow = 0;  // ... for a full event queue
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
  std::unique_ptr<Hub> hub_;
};

// 32 hex digits from std::random_device.
std::string generate_token();

// "127.0.0.1:8080", "[::1]:8080", "localhost:8080" (as 127.0.0.1) → address and port.
std::optional<std::pair<std::string, std::uint16_t>> parse_listen_address(std::string_view text);

}  // namespace softarm::server
