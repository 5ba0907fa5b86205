#include "server/http_hub.hpp"

#include <boost/asio/dispatch.hpp>
#include <boost/asio/strand.hpp>
#include <boost/beast/core/bind_handler.hpp>
#include <boost/beast/http/error.hpp>
#include <boost/beast/http/field.hpp>
#include <boost/beast/websocket/error.hpp>

#include <pthread.h>
#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <iostream>
#include <limits>
#include <stdexcept>

#include "server/foxglove_channels.hpp"
#include "server/foxglove_session.hpp"
#include "server/http_session.hpp"
#include "server/http_util.hpp"
#include "server/prometheus.hpp"
#include "server/ws_session.hpp"

namespace softarm::server {

namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;
using http_util::dump;
using http_util::lower;
using http_util::trim;

namespace {

constexpr std::string_view kTokenCookie = "softarm_token";
constexpr auto kAcceptRetry = std::chrono::milliseconds(100);  // after an accept error (e.g. EMFILE)

// Expected ends of a connection, not worth a log line.
bool is_expected_close(const beast::error_code& ec) {
  return ec == net::error::operation_aborted || ec == websocket::error::closed || ec == http::error::end_of_stream ||
         ec == http::error::partial_message || ec == beast::error::timeout || ec == net::error::eof ||
         ec == net::error::connection_reset || ec == net::error::broken_pipe || ec == net::error::not_connected ||
         ec == net::error::bad_descriptor;
}

// The live sessions of a registry (its mutex held by the caller).
template <class Session>
std::vector<std::shared_ptr<Session>> live_sessions(const std::map<std::uint64_t, std::weak_ptr<Session>>& registry) {
  std::vector<std::shared_ptr<Session>> out;
  out.reserve(registry.size());
  for (const auto& [id, weak] : registry)
    if (auto session = weak.lock()) out.push_back(std::move(session));
  return out;
}

// One key per address: an IPv4 peer reaching an IPv6 socket counts as its IPv4 address.
std::string peer_key(const net::ip::address& address) {
  if (address.is_v6() && address.to_v6().is_v4_mapped())
    return net::ip::make_address_v4(net::ip::v4_mapped, address.to_v6()).to_string();
  return address.to_string();
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Lease

ApiResult lease_held_error(const std::string& holder) {
  Json details = Json::object();
  details["holder"] = holder;
  return api_error(409, "lease_held", "another operator (" + holder + ") holds the control lease", std::move(details));
}

Lease::Outcome Lease::acquire(std::uint64_t client, const std::string& name) {
  if (holder_ && *holder_ != client) return {false, name_, {}, false};
  const bool changed = !holder_;
  if (changed) {
    holder_ = client;
    name_ = name;
    key_ = generate_token();
  }
  return {true, name_, key_, changed};
}

bool Lease::release(std::uint64_t client) {
  if (!holder_ || *holder_ != client) return false;
  holder_.reset();
  name_.clear();
  key_.clear();
  return true;
}

std::optional<std::string> Lease::blocker(std::optional<std::uint64_t> requester, std::string_view key) const {
  if (!holder_) return std::nullopt;
  if (requester && *requester == *holder_) return std::nullopt;
  if (!key.empty() && http_util::constant_time_equals(key, key_)) return std::nullopt;
  return name_;
}

std::optional<std::string> Lease::holder() const {
  if (!holder_) return std::nullopt;
  return name_;
}

// ---------------------------------------------------------------------------------------------
// ConnectionLimits

ConnectionLimits::ConnectionLimits(ConnectionLimitOptions options) : options_(options) {
  if (options_.max_connections < 1 || options_.max_per_peer < 1 || options_.max_idle < 1 ||
      options_.max_idle_per_peer < 1)
    throw std::invalid_argument("connection limits must be >= 1");
}

bool ConnectionLimits::evict_oldest(const Order& order, std::optional<Id> keep, std::vector<Id>& evicted) {
  for (const auto& entry : order) {
    const Id victim = entry.second;
    if (keep && victim == *keep) continue;
    evicted.push_back(victim);
    remove(victim);  // erases from order (maybe order itself): return at once
    ++evicted_total_;
    return true;
  }
  return false;
}

ConnectionLimits::Admission ConnectionLimits::admit(Id id, const std::string& peer) {
  Admission out;
  const auto existing = peers_.find(peer);
  const std::size_t peer_open = existing == peers_.end() ? 0 : existing->second.open;
  // Room for one more: at most one eviction is needed, from the peer when its own limit is the
  // one that is full (that frees a global slot too).
  if (peer_open >= options_.max_per_peer) {
    if (!evict_oldest(existing->second.idle, std::nullopt, out.evicted)) {
      ++refused_total_;
      return out;
    }
  } else if (entries_.size() >= options_.max_connections) {
    if (!evict_oldest(idle_, std::nullopt, out.evicted)) {
      ++refused_total_;
      return out;
    }
  }
  Entry& entry = entries_[id];
  entry.peer = peer;
  entry.idle = false;
  ++peers_[peer].open;
  make_idle(id, entry);
  out.admitted = true;
  // Never the newcomer: it is the newest idle connection, and the limits are >= 1.
  Peer& mine = peers_[peer];
  if (mine.idle.size() > options_.max_idle_per_peer) evict_oldest(mine.idle, id, out.evicted);
  if (idle_.size() > options_.max_idle) evict_oldest(idle_, id, out.evicted);
  return out;
}

void ConnectionLimits::make_idle(Id id, Entry& entry) {
  if (entry.idle) return;
  entry.idle = true;
  entry.since = ++clock_;
  idle_.emplace(entry.since, id);
  peers_[entry.peer].idle.emplace(entry.since, id);
}

void ConnectionLimits::make_busy(Id id, Entry& entry) {
  if (!entry.idle) return;
  entry.idle = false;
  idle_.erase({entry.since, id});
  peers_[entry.peer].idle.erase({entry.since, id});
}

bool ConnectionLimits::busy(Id id) {
  const auto it = entries_.find(id);
  if (it == entries_.end()) return false;
  make_busy(id, it->second);
  return true;
}

std::vector<ConnectionLimits::Id> ConnectionLimits::idle(Id id) {
  std::vector<Id> evicted;
  const auto it = entries_.find(id);
  if (it == entries_.end() || it->second.idle) return evicted;
  const std::string peer = it->second.peer;
  make_idle(id, it->second);
  Peer& mine = peers_[peer];
  if (mine.idle.size() > options_.max_idle_per_peer) evict_oldest(mine.idle, id, evicted);
  if (idle_.size() > options_.max_idle) evict_oldest(idle_, id, evicted);
  return evicted;
}

void ConnectionLimits::remove(Id id) {
  const auto it = entries_.find(id);
  if (it == entries_.end()) return;
  make_busy(id, it->second);
  const auto peer = peers_.find(it->second.peer);
  if (peer != peers_.end() && --peer->second.open == 0) peers_.erase(peer);
  entries_.erase(it);
}

std::size_t ConnectionLimits::count_of(const std::string& peer) const {
  const auto it = peers_.find(peer);
  return it == peers_.end() ? 0 : it->second.open;
}

// ---------------------------------------------------------------------------------------------
// WorkerPool

WorkerPool::WorkerPool(std::size_t threads, int nice_increment, std::string name,
                       std::function<void(std::string_view)> log)
    : guard_(net::make_work_guard(ioc_)) {
  for (std::size_t i = 0; i < threads; ++i) {
    threads_.emplace_back([this, nice_increment, name, log] {
      pthread_setname_np(pthread_self(), name.substr(0, 15).c_str());
      if (nice_increment != 0) {
        // Linux keeps a nice value per thread: this lowers only this worker.
        const auto tid = static_cast<id_t>(gettid());
        errno = 0;
        const int now = getpriority(PRIO_PROCESS, tid);
        if (errno == 0) (void)setpriority(PRIO_PROCESS, tid, std::min(19, now + nice_increment));
      }
      for (;;) {
        try {
          ioc_.run();
          return;
        } catch (const std::exception& e) {
          if (log) log(name + ": " + e.what());
        }
      }
    });
  }
}

WorkerPool::~WorkerPool() { join(); }

void WorkerPool::join() {
  guard_.reset();
  for (std::thread& thread : threads_) thread.join();
  threads_.clear();
}

// ---------------------------------------------------------------------------------------------
// ConnectionSlot

ConnectionSlot& ConnectionSlot::operator=(ConnectionSlot&& other) noexcept {
  if (this != &other) {
    if (hub_) hub_->connection_closed(id_);
    hub_ = std::exchange(other.hub_, nullptr);
    id_ = other.id_;
  }
  return *this;
}

ConnectionSlot::~ConnectionSlot() {
  if (hub_) hub_->connection_closed(id_);
}

// ---------------------------------------------------------------------------------------------
// Relays Api events to a hub that may be gone: the callback given to Api::on_event owns this.

class EventRelay {
 public:
  explicit EventRelay(Hub* hub) : hub_(hub) {}
  void deliver(const Json& event) {
    std::lock_guard lock(mutex_);
    if (hub_) hub_->broadcast_event(event);
  }
  void detach() {
    std::lock_guard lock(mutex_);
    hub_ = nullptr;
  }

 private:
  std::mutex mutex_;
  Hub* hub_;
};

// ---------------------------------------------------------------------------------------------
// Hub

namespace {

ConnectionLimitOptions limit_options(const HttpServerOptions& o) {
  ConnectionLimitOptions out;
  out.max_connections = o.max_connections;
  out.max_per_peer = o.max_connections_per_peer;
  out.max_idle = o.max_idle_connections;
  out.max_idle_per_peer = o.max_idle_per_peer;
  return out;
}

const HttpServerOptions& checked(const HttpServerOptions& o) {
  if (o.token.empty()) throw std::invalid_argument("HttpServer: a token is required");
  // Unreserved URL characters only: the token goes verbatim into URLs, cookies and headers.
  for (const char c : o.token) {
    if (!std::isalnum(static_cast<unsigned char>(c)) && c != '-' && c != '.' && c != '_' && c != '~')
      throw std::invalid_argument("HttpServer: the token may hold only A-Z a-z 0-9 - . _ ~");
  }
  if (!(o.state_rate_hz > 0.0 && o.state_rate_hz <= 1000.0))
    throw std::invalid_argument("HttpServer: state_rate_hz must be in (0, 1000]");
  if (o.threads < 1 || o.worker_threads < 1 || o.ws_worker_threads < 1)
    throw std::invalid_argument("HttpServer: threads, worker_threads and ws_worker_threads must be >= 1");
  if (o.worker_nice < 0 || o.worker_nice > 19)
    throw std::invalid_argument("HttpServer: worker_nice must be in [0, 19]");
  if (o.max_downloads < 1 || o.ws_queue_limit < 1 || o.ws_reply_limit < 1 || o.max_ws_clients < 1 ||
      o.max_connections < 1 || o.max_connections_per_peer < 1 || o.max_idle_connections < 1 ||
      o.max_idle_per_peer < 1 || o.body_limit < 1 || o.ws_message_limit < 1)
    throw std::invalid_argument("HttpServer: every limit must be >= 1");
  if (o.ws_stall_timeout <= std::chrono::milliseconds::zero() || o.lease_timeout <= std::chrono::milliseconds::zero() ||
      o.http_timeout <= std::chrono::milliseconds::zero() || o.http_head_timeout <= std::chrono::milliseconds::zero())
    throw std::invalid_argument("HttpServer: timeouts must be > 0");
  for (const std::string& host : o.allowed_hosts)
    if (!http_util::host_of(host)) throw std::invalid_argument("HttpServer: not a host name: '" + host + "'");
  return o;
}

}  // namespace

Hub::Hub(Api& api, HttpServerOptions options)
    : api_(api), options_(checked(options)), limits_(limit_options(options_)), chain_(api.chain_model()) {
  relay_ = std::make_shared<EventRelay>(this);
  api_.on_event([relay = relay_](const Json& event) { relay->deliver(event); });
}

Hub::~Hub() {
  stop();
  relay_->detach();
}

tcp::endpoint Hub::start() {
  std::lock_guard lock(lifecycle_mutex_);
  if (started_) throw std::logic_error("HttpServer: start() called twice");
  const tcp::endpoint endpoint(net::ip::make_address(options_.address), options_.port);

  ioc_.emplace(options_.threads);
  try {
    acceptor_.emplace(net::make_strand(*ioc_));
    acceptor_->open(endpoint.protocol());
    acceptor_->set_option(net::socket_base::reuse_address(true));
    acceptor_->bind(endpoint);
    acceptor_->listen(net::socket_base::max_listen_connections);
  } catch (...) {
    acceptor_.reset();
    ioc_.reset();
    throw;
  }
  bound_ = acceptor_->local_endpoint();
  started_ = true;

  const std::string port = std::to_string(bound_.port());
  own_origins_ = {"http://127.0.0.1:" + port, "http://localhost:" + port, "http://[::1]:" + port};
  const net::ip::address address = bound_.address();
  if (!address.is_loopback() && !address.is_unspecified()) {
    own_origins_.push_back(address.is_v6() ? "http://[" + address.to_string() + "]:" + port
                                           : "http://" + address.to_string() + ":" + port);
  }
  for (const std::string& origin : options_.extra_origins) own_origins_.push_back(lower(origin));
  for (const std::string& host : options_.allowed_hosts) allowed_hosts_.push_back(*http_util::host_of(host));

  auto log_line = [this](std::string_view line) { log(line); };
  work_pool_.emplace(static_cast<std::size_t>(options_.worker_threads), options_.worker_nice, "softarm-api", log_line);
  client_pool_.emplace(static_cast<std::size_t>(options_.ws_worker_threads), 0, "softarm-ws-api", log_line);
  export_pool_.emplace(options_.max_downloads, options_.worker_nice, "softarm-export", log_line);
  accept_retry_timer_.emplace(acceptor_->get_executor());
  state_timer_.emplace(net::make_strand(*ioc_));
  state_period_ = std::chrono::duration_cast<std::chrono::steady_clock::duration>(
      std::chrono::duration<double>(1.0 / options_.state_rate_hz));
  next_tick_ = std::chrono::steady_clock::now();
  net::dispatch(acceptor_->get_executor(), [this] { do_accept(); });
  net::dispatch(state_timer_->get_executor(), [this] { schedule_state_tick(); });

  for (int i = 0; i < options_.threads; ++i) {
    threads_.emplace_back([this] {
      pthread_setname_np(pthread_self(), "softarm-net");
      for (;;) {
        try {
          ioc_->run();
          return;
        } catch (const std::exception& e) {
          log(std::string("network thread: ") + e.what());
        }
      }
    });
  }
  return bound_;
}

// The order matters: no network thread may post work after the pools are joined, and what is
// still queued (sessions included) is destroyed with the io_context while everything it
// touches is alive.
void Hub::stop() {
  std::lock_guard lock(lifecycle_mutex_);
  if (!started_ || stopped_) return;
  stopped_ = true;
  stopping_.store(true, std::memory_order_release);
  relay_->detach();
  net::post(acceptor_->get_executor(), [this] {
    beast::error_code ignored;
    acceptor_->close(ignored);
    accept_retry_timer_->cancel();
  });
  net::post(state_timer_->get_executor(), [this] { state_timer_->cancel(); });
  for (const auto& session : ws_snapshot()) session->close();
  for (const auto& session : foxglove_snapshot()) session->close();

  ioc_->stop();
  for (std::thread& thread : threads_) thread.join();
  threads_.clear();
  work_pool_->join();
  client_pool_->join();
  export_pool_->join();
  state_timer_.reset();
  accept_retry_timer_.reset();
  acceptor_.reset();
  ioc_.reset();
  work_pool_.reset();
  client_pool_.reset();
  export_pool_.reset();
}

void Hub::do_accept() {
  acceptor_->async_accept(net::make_strand(*ioc_), beast::bind_front_handler(&Hub::on_accept, this));
}

void Hub::on_accept(beast::error_code ec, tcp::socket socket) {
  if (ec == net::error::operation_aborted || stopping()) return;
  if (ec) {
    fail(ec, "accept");
    accept_retry_timer_->expires_after(kAcceptRetry);
    accept_retry_timer_->async_wait([this](beast::error_code wait_ec) {
      if (!wait_ec && !stopping()) do_accept();
    });
    return;
  }
  beast::error_code peer_ec;
  const tcp::endpoint peer = socket.remote_endpoint(peer_ec);
  if (!peer_ec) {
    beast::error_code ignored;
    socket.set_option(tcp::no_delay(true), ignored);
    const std::uint64_t id = next_connection_id_++;
    auto session = std::make_shared<HttpSession>(*this, std::move(socket));
    bool admitted = false;
    std::vector<std::shared_ptr<HttpSession>> evicted;
    {
      std::lock_guard lock(limits_mutex_);
      ConnectionLimits::Admission admission = limits_.admit(id, peer_key(peer.address()));
      admitted = admission.admitted;
      if (admitted) http_sessions_[id] = session;
      evicted = take_sessions_locked(admission.evicted);
    }
    for (const auto& victim : evicted) victim->evict();
    // Accepts run one at a time on the acceptor's strand, so nothing evicts the newcomer before
    // it holds its slot. A refused one is closed with its session.
    if (admitted) session->run(ConnectionSlot(this, id));
  }
  do_accept();
}

std::vector<std::shared_ptr<HttpSession>> Hub::take_sessions_locked(const std::vector<std::uint64_t>& ids) {
  std::vector<std::shared_ptr<HttpSession>> out;
  for (const std::uint64_t id : ids) {
    const auto it = http_sessions_.find(id);
    if (it == http_sessions_.end()) continue;
    if (auto session = it->second.lock()) out.push_back(std::move(session));
    http_sessions_.erase(it);
  }
  return out;
}

bool Hub::request_head_received(std::uint64_t connection) {
  std::lock_guard lock(limits_mutex_);
  return limits_.busy(connection);
}

void Hub::awaiting_request(std::uint64_t connection) {
  std::vector<std::shared_ptr<HttpSession>> evicted;
  {
    std::lock_guard lock(limits_mutex_);
    evicted = take_sessions_locked(limits_.idle(connection));
  }
  for (const auto& victim : evicted) victim->evict();
}

void Hub::connection_closed(std::uint64_t connection) {
  std::lock_guard lock(limits_mutex_);
  limits_.remove(connection);
  http_sessions_.erase(connection);
}

void Hub::schedule_state_tick() {
  const auto now = std::chrono::steady_clock::now();
  next_tick_ += state_period_;
  if (next_tick_ < now) next_tick_ = now + state_period_;  // behind by a whole period: skip it
  state_timer_->expires_at(next_tick_);
  state_timer_->async_wait(beast::bind_front_handler(&Hub::on_state_tick, this));
}

// One serialisation per tick, shared by every client.
void Hub::on_state_tick(beast::error_code ec) {
  if (ec || stopping()) return;
  const auto sessions = ws_snapshot();
  const auto foxglove = foxglove_snapshot();
  if (!sessions.empty() || !foxglove.empty()) {
    try {
      Json state = api_.state();
      if (!sessions.empty()) {
        const auto message = std::make_shared<const std::string>(dump(state));
        for (const auto& session : sessions) session->offer_state(message);
      }
      if (!foxglove.empty()) offer_foxglove_tick(foxglove, std::move(state));
    } catch (const std::exception& e) {
      log(std::string("state: ") + e.what());
    }
  }
  schedule_state_tick();
}

namespace {

double number_or_nan(const Json& value) {
  return value.is_number() ? value.get<double>() : std::numeric_limits<double>::quiet_NaN();
}

control::Vec3 vec_or_nan(const Json& value) {
  control::Vec3 out = control::Vec3::Constant(std::numeric_limits<double>::quiet_NaN());
  if (value.is_array())
    for (std::size_t i = 0; i < 3 && i < value.size(); ++i) out[static_cast<Eigen::Index>(i)] = number_or_nan(value[i]);
  return out;
}

}  // namespace

// The tick's Foxglove payloads, from the same state message as /ws's: once, for every client.
void Hub::offer_foxglove_tick(const std::vector<std::shared_ptr<FoxgloveSession>>& sessions, Json state) {
  auto tick = std::make_shared<FoxgloveTick>();
  const auto t = state.find("t_s");
  tick->stamp_ns = foxglove::to_ns(t != state.end() ? number_or_nan(*t) : 0.0);
  foxglove_stamp_ns_.store(tick->stamp_ns, std::memory_order_relaxed);
  control::Sample sample{};
  sample.t_s = t != state.end() ? number_or_nan(*t) : 0.0;
  sample.tip_m = vec_or_nan(state["tip_m"]);
  sample.target_m = vec_or_nan(state["target_m"]);
  std::string text;
  foxglove::append_pose(sample.tip_m, tick->stamp_ns, text);
  tick->payloads[foxglove::kTip] = std::make_shared<const std::string>(std::move(text));
  text = {};
  foxglove::append_pose(sample.target_m, tick->stamp_ns, text);
  tick->payloads[foxglove::kTarget] = std::make_shared<const std::string>(std::move(text));
  if (chain_) {
    const Json& segments = state["segments"];
    for (std::size_t j = 0; j < segments.size() && j < static_cast<std::size_t>(control::kMaxFmas); ++j) {
      sample.fma[j].theta_rad = number_or_nan(segments[j]["theta_rad"]);
      sample.fma[j].phi_rad = number_or_nan(segments[j]["phi_rad"]);
    }
    text = {};
    foxglove::append_arm_scene(*chain_, sample, tick->stamp_ns, text);
    tick->payloads[foxglove::kScene] = std::make_shared<const std::string>(std::move(text));
  }
  state.erase("type");  // the channel carries the state's fields
  tick->payloads[foxglove::kState] = std::make_shared<const std::string>(dump(state));
  const std::shared_ptr<const FoxgloveTick> shared = std::move(tick);
  for (const auto& session : sessions) session->offer_tick(shared);
}

// Each event as a foxglove.Log on /softarm/events, and the parameters it changes.
void Hub::offer_foxglove_event(const Json& event) {
  const auto sessions = foxglove_snapshot();
  if (sessions.empty()) return;
  const auto kind = event.find("event");
  const std::string name = kind != event.end() && kind->is_string() ? kind->get<std::string>() : std::string();
  const std::uint64_t stamp_ns = foxglove_stamp_ns();
  std::string text;
  foxglove::append_event_log(name, event.dump(), stamp_ns, text);
  const auto log_payload = std::make_shared<const std::string>(std::move(text));
  std::shared_ptr<const FoxgloveParameterUpdate> update;
  if (std::vector<Json> changed = foxglove_parameters_of_event(event); !changed.empty())
    update = std::make_shared<const FoxgloveParameterUpdate>(FoxgloveParameterUpdate{std::move(changed)});
  for (const auto& session : sessions) {
    session->offer_event(log_payload, stamp_ns);
    if (update) session->offer_parameters(update);
  }
}

std::shared_ptr<const std::string> Hub::foxglove_workspace() {
  std::lock_guard lock(workspace_mutex_);
  // Api::workspace() is computed once when the App starts; it does not change while it runs.
  if (!workspace_built_ && chain_) {
    const Json workspace = api_.workspace();
    std::vector<control::Vec3> points;
    const auto found = workspace.find("points_m");
    if (found != workspace.end() && found->is_array()) {
      points.reserve(found->size());
      for (const Json& p : *found) points.push_back(vec_or_nan(p));  // the scene takes a cap of them
    }
    std::string text;
    foxglove::append_workspace_scene(*chain_, points, foxglove_stamp_ns(), text);
    workspace_scene_ = std::make_shared<const std::string>(std::move(text));
    workspace_built_ = true;
  }
  return workspace_scene_;
}

void Hub::log(std::string_view line) const {
  if (options_.log) {
    options_.log(line);
  } else {
    std::cerr << "softarm: http: " << line << '\n';
  }
}

void Hub::fail(const beast::error_code& ec, const char* what) const {
  if (is_expected_close(ec)) return;
  log(std::string(what) + ": " + ec.message());
}

bool Hub::token_matches(std::string_view given) const { return http_util::constant_time_equals(given, options_.token); }

bool Hub::authorized(const HttpRequest& req, const std::map<std::string, std::string>* query) const {
  const auto authorizations = req.equal_range(http::field::authorization);
  for (auto header = authorizations.first; header != authorizations.second; ++header) {
    const std::string_view value = trim(header->value());
    if (value.size() > 7 && http_util::iequals(value.substr(0, 7), "bearer ") && token_matches(trim(value.substr(7))))
      return true;
  }
  const auto cookie_headers = req.equal_range(http::field::cookie);
  for (auto header = cookie_headers.first; header != cookie_headers.second; ++header) {
    std::string_view cookies = header->value();
    while (!cookies.empty()) {
      const std::size_t semicolon = cookies.find(';');
      const std::string_view pair = trim(cookies.substr(0, semicolon));
      cookies = semicolon == std::string_view::npos ? std::string_view{} : cookies.substr(semicolon + 1);
      const std::size_t eq = pair.find('=');
      if (eq != std::string_view::npos && trim(pair.substr(0, eq)) == kTokenCookie &&
          token_matches(trim(pair.substr(eq + 1))))
        return true;
    }
  }
  if (query) {
    const auto token = query->find("token");
    if (token != query->end() && token_matches(token->second)) return true;
  }
  return false;
}

bool Hub::origin_allowed(const HttpRequest& req) const {
  const auto header = req.find(http::field::origin);
  if (header == req.end()) return true;  // not a browser's cross-origin request
  const std::string origin = lower(trim(header->value()));
  if (std::find(own_origins_.begin(), own_origins_.end(), origin) != own_origins_.end()) return true;
  // The page's own origin, by the Host it reached us with (host_allowed has vetted that name).
  const auto host = req.find(http::field::host);
  return host != req.end() && origin == "http://" + lower(trim(host->value()));
}

bool Hub::host_allowed(const HttpRequest& req) const {
  const auto header = req.find(http::field::host);
  // Browsers always send Host; a request without one is not a rebinding attack.
  if (header == req.end()) return true;
  const std::optional<std::string> host = http_util::host_of(header->value());
  if (!host) return false;
  if (std::find(allowed_hosts_.begin(), allowed_hosts_.end(), *host) != allowed_hosts_.end()) return true;
  const net::ip::address listen = bound_.address();
  const bool local = listen.is_loopback() || listen.is_unspecified();
  beast::error_code ec;
  const net::ip::address literal = net::ip::make_address(*host, ec);
  if (ec) return local && (*host == "localhost" || host->ends_with(".localhost"));
  // An address literal cannot be rebound.
  return listen.is_unspecified() || literal == listen || (local && literal.is_loopback());
}

bool Hub::try_open_ws() {
  std::size_t current = ws_clients_.load();
  do {
    if (current >= options_.max_ws_clients) return false;
  } while (!ws_clients_.compare_exchange_weak(current, current + 1));
  return true;
}

bool Hub::try_begin_download() {
  std::size_t current = downloads_.load();
  do {
    if (current >= options_.max_downloads) return false;
  } while (!downloads_.compare_exchange_weak(current, current + 1));
  return true;
}

void Hub::add_ws(std::uint64_t id, std::weak_ptr<WsSession> session) {
  std::lock_guard lock(hub_mutex_);
  ws_sessions_[id] = std::move(session);
}

void Hub::remove_ws(std::uint64_t id) {
  std::lock_guard lock(hub_mutex_);
  ws_sessions_.erase(id);
}

void Hub::add_foxglove(std::uint64_t id, std::weak_ptr<FoxgloveSession> session) {
  std::lock_guard lock(hub_mutex_);
  foxglove_sessions_[id] = std::move(session);
}

void Hub::remove_foxglove(std::uint64_t id) {
  std::lock_guard lock(hub_mutex_);
  foxglove_sessions_.erase(id);
}

std::vector<std::shared_ptr<FoxgloveSession>> Hub::foxglove_snapshot() const {
  std::lock_guard lock(hub_mutex_);
  return live_sessions(foxglove_sessions_);
}

std::vector<std::shared_ptr<WsSession>> Hub::ws_snapshot() const {
  std::lock_guard lock(hub_mutex_);
  return live_sessions(ws_sessions_);
}

void Hub::post_to_all_locked(const std::shared_ptr<const std::string>& msg, std::optional<std::uint64_t> except,
                             std::vector<std::shared_ptr<WsSession>>& keep) {
  for (const auto& [id, weak] : ws_sessions_) {
    if (except && id == *except) continue;
    if (auto session = weak.lock()) {
      session->offer_event(msg);
      keep.push_back(std::move(session));
    }
  }
}

Lease::Outcome Hub::acquire_lease(std::uint64_t id, const std::string& name) {
  std::vector<std::shared_ptr<WsSession>> keep;
  std::lock_guard lock(hub_mutex_);
  Lease::Outcome outcome = lease_.acquire(id, name);
  if (outcome.changed) {
    Json event = Json::object();
    event["type"] = "lease";
    event["granted"] = false;  // to each recipient: not you
    event["holder"] = name;
    post_to_all_locked(std::make_shared<const std::string>(dump(event)), id, keep);
  }
  return outcome;
}

bool Hub::release_lease(std::uint64_t id) {
  std::vector<std::shared_ptr<WsSession>> keep;
  std::lock_guard lock(hub_mutex_);
  if (!lease_.release(id)) return false;
  Json event = Json::object();
  event["type"] = "lease";
  event["granted"] = false;
  event["holder"] = nullptr;
  post_to_all_locked(std::make_shared<const std::string>(dump(event)), std::nullopt, keep);
  return true;
}

std::optional<std::string> Hub::lease_blocker(std::optional<std::uint64_t> requester, std::string_view key) const {
  std::lock_guard lock(hub_mutex_);
  return lease_.blocker(requester, key);
}

Json Hub::lease_holder_json() const {
  std::lock_guard lock(hub_mutex_);
  const std::optional<std::string> holder = lease_.holder();
  return holder ? Json(*holder) : Json(nullptr);
}

void Hub::broadcast_event(const Json& event) {
  const auto message = std::make_shared<const std::string>(dump(event));
  {
    std::vector<std::shared_ptr<WsSession>> keep;
    std::lock_guard lock(hub_mutex_);
    post_to_all_locked(message, std::nullopt, keep);
  }
  try {
    offer_foxglove_event(event);
  } catch (const std::exception& e) {
    log(std::string("foxglove event: ") + e.what());
  }
}

HttpServerStats Hub::stats() const {
  HttpServerStats out;
  {
    std::lock_guard lock(limits_mutex_);
    out.connections = limits_.size();
    out.idle_connections = limits_.idle_count();
    out.connections_evicted = limits_.evicted_total();
    out.connections_refused = limits_.refused_total();
  }
  out.head_timeouts = head_timeouts_.load();
  out.ws_clients = ws_clients_.load();
  out.http_requests = http_requests_.load();
  out.ws_states_sent = states_sent.load();
  out.ws_states_replaced = states_replaced.load();
  out.ws_dropped_stalled = dropped_stalled.load();
  out.ws_dropped_overflow = dropped_overflow.load();
  out.ws_read_pauses = ws_read_pauses.load();
  out.foxglove_sent = foxglove_sent.load();
  out.foxglove_replaced = foxglove_replaced.load();
  out.foxglove_dropped_stalled = foxglove_dropped_stalled.load();
  out.foxglove_dropped_overflow = foxglove_dropped_overflow.load();
  out.lease_held = lease_blocker(std::nullopt).has_value();
  return out;
}

std::string Hub::metrics_text() const {
  const HttpServerStats s = stats();
  PrometheusText out;
  out.metric("softarm_http_connections", "gauge", "Open HTTP and WebSocket connections.", s.connections)
      .metric("softarm_http_idle_connections", "gauge", "Connections waiting for a request head.", s.idle_connections);
  out.family("softarm_http_connections_closed_total", "counter", "Connections the server closed early, by reason.")
      .sample("softarm_http_connections_closed_total", s.connections_evicted, "reason=\"evicted\"")
      .sample("softarm_http_connections_closed_total", s.connections_refused, "reason=\"refused\"")
      .sample("softarm_http_connections_closed_total", s.head_timeouts, "reason=\"head_timeout\"");
  out.metric("softarm_http_requests_total", "counter", "HTTP requests read.", s.http_requests)
      .metric("softarm_ws_clients", "gauge", "WebSocket clients connected.", s.ws_clients)
      .metric("softarm_ws_states_sent_total", "counter", "State messages written to WebSocket clients.",
              s.ws_states_sent)
      .metric("softarm_ws_dropped_frames_total", "counter",
              "State messages replaced by a newer one before a slow client took them.", s.ws_states_replaced);
  out.family("softarm_ws_dropped_clients_total", "counter", "WebSocket clients dropped, by reason.")
      .sample("softarm_ws_dropped_clients_total", s.ws_dropped_stalled, "reason=\"stalled\"")
      .sample("softarm_ws_dropped_clients_total", s.ws_dropped_overflow, "reason=\"overflow\"");
  out.metric("softarm_ws_read_pauses_total", "counter", "Reads held back until a client's replies drained.",
             s.ws_read_pauses)
      .metric("softarm_foxglove_messages_sent_total", "counter",
              "Newest-wins messages (state, tip, target, scene, time) written to Foxglove clients.", s.foxglove_sent)
      .metric("softarm_foxglove_dropped_frames_total", "counter",
              "Foxglove messages replaced by a newer one before a slow client took them.", s.foxglove_replaced);
  out.family("softarm_foxglove_dropped_clients_total", "counter", "Foxglove clients dropped, by reason.")
      .sample("softarm_foxglove_dropped_clients_total", s.foxglove_dropped_stalled, "reason=\"stalled\"")
      .sample("softarm_foxglove_dropped_clients_total", s.foxglove_dropped_overflow, "reason=\"overflow\"");
  out.metric("softarm_lease_held", "gauge", "1 while an operator holds the control lease.", s.lease_held ? 1 : 0);
  return out.take();
}

std::string Hub::dashboard_url() const {
  const net::ip::address address = bound_.address();
  std::string host = address.is_unspecified() ? "127.0.0.1" : address.to_string();
  if (address.is_v6() && !address.is_unspecified()) host = "[" + host + "]";
  return "http://" + host + ":" + std::to_string(bound_.port()) + "/?token=" + options_.token;
}

}  // namespace softarm::server
