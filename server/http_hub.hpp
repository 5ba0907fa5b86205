// What every connection of the HTTP / WebSocket transport shares (server/http_server.hpp): the
// listener and network threads, the worker pools, access checks (token, Origin, Host), the
// connection limits, the WebSocket registry with its broadcasts and the operator lease. Lease and
// ConnectionLimits are plain classes (no locks, no sockets) so they can be tested alone; the Hub
// guards each with its own mutex.
#pragma once

#include <boost/asio/executor_work_guard.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/beast/core/error.hpp>
#include <boost/beast/http/message.hpp>
#include <boost/beast/http/string_body.hpp>

#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <set>
#include <string>
#include <string_view>
#include <thread>
#include <utility>
#include <vector>

#include "server/api.hpp"
#include "server/http_server.hpp"

namespace softarm::server {

using HttpRequest = boost::beast::http::request<boost::beast::http::string_body>;

// One operator at a time (SPEC §5): the client that acquired the lease controls; everyone else's
// control requests are refused until it releases it (the WebSocket session ends it on disconnect
// and on silence). The holder's HTTP requests carry its key (X-Softarm-Lease), compared in
// constant time.
// The 409 lease_held a control request gets while another operator holds the lease.
ApiResult lease_held_error(const std::string& holder);

class Lease {
 public:
  struct Outcome {
    bool granted = false;
    std::string holder;    // the holder's name (the requester's own when granted)
    std::string key;       // granted: the key for the holder's HTTP requests
    bool changed = false;  // granted now (it was free): the others must be told
  };

  // Grants the lease to client unless someone else holds it; a holder asking again keeps its key.
  Outcome acquire(std::uint64_t client, const std::string& name);
  // Ends client's lease; false if it did not hold it.
  bool release(std::uint64_t client);
  // The holder's name if someone other than requester holds the lease and key is not its key.
  std::optional<std::string> blocker(std::optional<std::uint64_t> requester, std::string_view key = {}) const;
  std::optional<std::string> holder() const;

 private:
  std::optional<std::uint64_t> holder_;
  std::string name_;
  std::string key_;
};

struct ConnectionLimitOptions {
  std::size_t max_connections = 256;   // open sockets
  std::size_t max_per_peer = 128;      // open sockets from one peer address
  std::size_t max_idle = 192;          // sockets waiting for a request head
  std::size_t max_idle_per_peer = 32;  // the same, from one peer address
};

// Which connections may stay open. A connection is idle from its accept until it has sent a
// complete request head, and again while it waits for its next request (keep-alive); it is busy
// while a request is read, answered or streamed, and as a WebSocket. When a new connection
// would break a limit, the oldest idle connection (of its peer, for the per-peer limits) is
// evicted to make room, so idle sockets can never lock out a client that sends a request at
// once: idle ones never hold more than max_idle slots, and a newcomer is refused only when every
// slot it could take is busy. Not thread-safe.
class ConnectionLimits {
 public:
  using Id = std::uint64_t;
  struct Admission {
    bool admitted = false;
    std::vector<Id> evicted;  // close these (already forgotten here)
  };

  explicit ConnectionLimits(ConnectionLimitOptions options);

  // A new connection from peer (idle). Refused only if a limit is full of busy connections.
  Admission admit(Id id, const std::string& peer);
  // id sent a complete request head; false if id is not open here (it was evicted).
  bool busy(Id id);
  // id waits for its next request; the connections evicted to keep the idle limits.
  std::vector<Id> idle(Id id);
  void remove(Id id);

  std::size_t size() const { return entries_.size(); }
  std::size_t idle_count() const { return idle_.size(); }
  std::size_t count_of(const std::string& peer) const;
  std::uint64_t evicted_total() const { return evicted_total_; }
  std::uint64_t refused_total() const { return refused_total_; }

 private:
  using Order = std::set<std::pair<std::uint64_t, Id>>;  // (idle since, id): oldest first
  struct Entry {
    std::string peer;
    bool idle = true;
    std::uint64_t since = 0;
  };
  struct Peer {
    std::size_t open = 0;
    Order idle;
  };

  void make_idle(Id id, Entry& entry);
  void make_busy(Id id, Entry& entry);
  // Evicts the oldest of order (not keep); false if there is none.
  bool evict_oldest(const Order& order, std::optional<Id> keep, std::vector<Id>& evicted);

  const ConnectionLimitOptions options_;
  std::map<Id, Entry> entries_;
  std::map<std::string, Peer> peers_;
  Order idle_;
  std::uint64_t clock_ = 0;
  std::uint64_t evicted_total_ = 0;
  std::uint64_t refused_total_ = 0;
};

// Threads running posted jobs, each at nice_increment above the process's priority, so CPU-bound
// jobs (plot renders, exports) cannot starve the network threads that answer e-stops.
class WorkerPool {
 public:
  WorkerPool(std::size_t threads, int nice_increment, std::string name, std::function<void(std::string_view)> log);
  ~WorkerPool();
  WorkerPool(const WorkerPool&) = delete;
  WorkerPool& operator=(const WorkerPool&) = delete;

  template <class F>
  void post(F&& job) {
    boost::asio::post(ioc_, std::forward<F>(job));
  }
  // Runs what is queued, then joins. Idempotent.
  void join();

 private:
  boost::asio::io_context ioc_;
  std::optional<boost::asio::executor_work_guard<boost::asio::io_context::executor_type>> guard_;
  std::vector<std::thread> threads_;
};

class Hub;
class HttpSession;
class WsSession;
class FoxgloveSession;
class EventRelay;

// A connection's place in the Hub's limits, given back when destroyed. Moves from the HTTP
// session to the WebSocket session on an upgrade.
class ConnectionSlot {
 public:
  ConnectionSlot() = default;
  ConnectionSlot(Hub* hub, std::uint64_t id) : hub_(hub), id_(id) {}
  ConnectionSlot(ConnectionSlot&& other) noexcept : hub_(std::exchange(other.hub_, nullptr)), id_(other.id_) {}
  ConnectionSlot& operator=(ConnectionSlot&& other) noexcept;
  ConnectionSlot(const ConnectionSlot&) = delete;
  ConnectionSlot& operator=(const ConnectionSlot&) = delete;
  ~ConnectionSlot();

  std::uint64_t id() const { return id_; }

 private:
  Hub* hub_ = nullptr;
  std::uint64_t id_ = 0;
};

class Hub {
 public:
  Hub(Api& api, HttpServerOptions options);
  ~Hub();
  Hub(const Hub&) = delete;
  Hub& operator=(const Hub&) = delete;

  boost::asio::ip::tcp::endpoint start();
  void stop();
  HttpServerStats stats() const;
  std::string metrics_text() const;
  std::string dashboard_url() const;

  Api& api() { return api_; }
  const HttpServerOptions& options() const { return options_; }
  bool stopping() const { return stopping_.load(std::memory_order_acquire); }
  void log(std::string_view line) const;
  // Logs ec unless it is an expected end of a connection.
  void fail(const boost::beast::error_code& ec, const char* what) const;

  bool token_matches(std::string_view given) const;
  // By Authorization: Bearer or the cookie; with query, also by its "token".
  bool authorized(const HttpRequest& req, const std::map<std::string, std::string>* query) const;
  // No Origin (not a browser's cross-origin request), one of ours, or this request's own host.
  bool origin_allowed(const HttpRequest& req) const;
  // Against DNS rebinding: the Host header names this server (README "Server").
  bool host_allowed(const HttpRequest& req) const;

  // Connection limits (ConnectionLimits): called by the sessions on their strands.
  bool request_head_received(std::uint64_t connection);  // false: evicted, close
  void awaiting_request(std::uint64_t connection);
  void connection_closed(std::uint64_t connection);

  bool try_open_ws();
  void ws_closed() { ws_clients_.fetch_sub(1); }
  bool try_begin_download();
  void end_download() { downloads_.fetch_sub(1); }
  void count_request() { http_requests_.fetch_add(1, std::memory_order_relaxed); }
  void count_head_timeout() { head_timeouts_.fetch_add(1, std::memory_order_relaxed); }
  // HTTP Api calls (plots, database, stop) at a lower priority.
  template <class F>
  void run_work(F&& job) {
    work_pool_->post(std::forward<F>(job));
  }
  // WebSocket client messages and hellos: their own lane, so a slow plot never delays them.
  template <class F>
  void run_client_work(F&& job) {
    client_pool_->post(std::forward<F>(job));
  }
  template <class F>
  void run_export(F&& job) {
    export_pool_->post(std::forward<F>(job));
  }

  std::uint64_t next_client_id() { return next_client_id_.fetch_add(1); }
  void add_ws(std::uint64_t id, std::weak_ptr<WsSession> session);
  void remove_ws(std::uint64_t id);
  // Foxglove clients (/foxglove): the state tick's channels and the events.
  void add_foxglove(std::uint64_t id, std::weak_ptr<FoxgloveSession> session);
  void remove_foxglove(std::uint64_t id);
  // The workspace scene (foxglove::append_workspace_scene of Api::workspace()), built once;
  // null without a kinematic model. Takes the Api's time: call it on the client lane.
  std::shared_ptr<const std::string> foxglove_workspace();
  // The plant time of the newest tick, as the Foxglove channels stamp it.
  std::uint64_t foxglove_stamp_ns() const { return foxglove_stamp_ns_.load(std::memory_order_relaxed); }

  // Lease, telling the other clients of each change.
  Lease::Outcome acquire_lease(std::uint64_t id, const std::string& name);
  bool release_lease(std::uint64_t id);
  std::optional<std::string> lease_blocker(std::optional<std::uint64_t> requester, std::string_view key = {}) const;
  Json lease_holder_json() const;

  void broadcast_event(const Json& event);

  std::atomic<std::uint64_t> states_sent{0};
  std::atomic<std::uint64_t> states_replaced{0};
  std::atomic<std::uint64_t> dropped_stalled{0};
  std::atomic<std::uint64_t> dropped_overflow{0};
  std::atomic<std::uint64_t> ws_read_pauses{0};
  // The same for Foxglove clients (latest = state, tip, target, scene and time messages).
  std::atomic<std::uint64_t> foxglove_sent{0};
  std::atomic<std::uint64_t> foxglove_replaced{0};
  std::atomic<std::uint64_t> foxglove_dropped_stalled{0};
  std::atomic<std::uint64_t> foxglove_dropped_overflow{0};

 private:
  void do_accept();
  void on_accept(boost::beast::error_code ec, boost::asio::ip::tcp::socket socket);
  void schedule_state_tick();
  void on_state_tick(boost::beast::error_code ec);
  std::vector<std::shared_ptr<WsSession>> ws_snapshot() const;
  std::vector<std::shared_ptr<FoxgloveSession>> foxglove_snapshot() const;
  void offer_foxglove_tick(const std::vector<std::shared_ptr<FoxgloveSession>>& sessions, Json state);
  void offer_foxglove_event(const Json& event);
  // Posts msg to every client but except, in the order of calls (hub_mutex_ held by the caller);
  // the sessions are handed back so they are released after the lock.
  void post_to_all_locked(const std::shared_ptr<const std::string>& msg, std::optional<std::uint64_t> except,
                          std::vector<std::shared_ptr<WsSession>>& keep);
  // The sessions of evicted connections, forgotten here (limits_mutex_ held); the caller closes
  // them after the lock.
  std::vector<std::shared_ptr<HttpSession>> take_sessions_locked(const std::vector<std::uint64_t>& ids);

  Api& api_;
  const HttpServerOptions options_;
  std::shared_ptr<EventRelay> relay_;

  std::mutex lifecycle_mutex_;
  bool started_ = false;
  bool stopped_ = false;
  std::atomic<bool> stopping_{false};
  std::optional<boost::asio::io_context> ioc_;
  std::optional<WorkerPool> work_pool_;
  std::optional<WorkerPool> client_pool_;
  std::optional<WorkerPool> export_pool_;
  std::optional<boost::asio::ip::tcp::acceptor> acceptor_;
  std::optional<boost::asio::steady_timer> accept_retry_timer_;
  std::optional<boost::asio::steady_timer> state_timer_;
  std::chrono::steady_clock::duration state_period_{};
  std::chrono::steady_clock::time_point next_tick_{};
  std::vector<std::thread> threads_;
  boost::asio::ip::tcp::endpoint bound_;
  std::vector<std::string> own_origins_;    // lower case
  std::vector<std::string> allowed_hosts_;  // lower case host names (not literals)

  mutable std::mutex limits_mutex_;
  ConnectionLimits limits_;
  std::map<std::uint64_t, std::weak_ptr<HttpSession>> http_sessions_;  // to evict

  mutable std::mutex hub_mutex_;
  std::map<std::uint64_t, std::weak_ptr<WsSession>> ws_sessions_;
  std::map<std::uint64_t, std::weak_ptr<FoxgloveSession>> foxglove_sessions_;
  Lease lease_;

  const std::optional<control::ChainModel> chain_;  // Api::chain_model(), for the scene
  std::atomic<std::uint64_t> foxglove_stamp_ns_{0};
  std::mutex workspace_mutex_;
  std::shared_ptr<const std::string> workspace_scene_;
  bool workspace_built_ = false;

  std::atomic<std::uint64_t> next_client_id_{1};
  std::uint64_t next_connection_id_ = 1;  // acceptor strand only
  std::atomic<std::size_t> ws_clients_{0};
  std::atomic<std::size_t> downloads_{0};
  std::atomic<std::uint64_t> http_requests_{0};
  std::atomic<std::uint64_t> head_timeouts_{0};
};

}  // namespace softarm::server
