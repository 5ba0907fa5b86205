#include "server/http_server.hpp"

#include <boost/asio/dispatch.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/strand.hpp>
#include <boost/asio/thread_pool.hpp>
#include <boost/asio/write.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <array>
#include <atomic>
#include <cctype>
#include <deque>
#include <future>
#include <iostream>
#include <map>
#include <mutex>
#include <random>
#include <stdexcept>
#include <thread>

#include "server/requests.hpp"

#ifndef SOFTARM_VERSION
#define SOFTARM_VERSION "dev"
#endif

namespace softarm::server {
namespace {

namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;
using Request = http::request<http::string_body>;
using namespace std::chrono_literals;

constexpr const char* kServerName = "softarm/" SOFTARM_VERSION;
constexpr std::string_view kTokenCookie = "softarm_token";
constexpr std::size_t kHeaderLimit = 16 * 1024;
constexpr std::size_t kMaxQueryParams = 32;
constexpr std::size_t kExportChunkBytes = 64 * 1024;  // gathered before one chunk is written
constexpr std::size_t kDrainBytes = 1024 * 1024;      // read and dropped after a refused body
constexpr auto kDrainTimeout = 1s;
constexpr auto kAcceptRetry = 100ms;                  // after an accept error (e.g. EMFILE)
constexpr auto kWsHandshakeTimeout = 10s;
constexpr auto kWsIdleTimeout = 30s;                  // pinged at half; no answer: closed

std::string dump(const Json& json) { return json.dump(-1, ' ', false, Json::error_handler_t::replace); }

// ---------------------------------------------------------------------------------------------
// Strings, paths, queries

char lower_char(char c) { return static_cast<char>(std::tolower(static_cast<unsigned char>(c))); }

std::string lower(std::string_view text) {
  std::string out(text);
  for (char& c : out) c = lower_char(c);
  return out;
}

bool iequals(std::string_view a, std::string_view b) {
  if (a.size() != b.size()) return false;
  for (std::size_t i = 0; i < a.size(); ++i)
    if (lower_char(a[i]) != lower_char(b[i])) return false;
  return true;
}

std::string_view trim(std::string_view text) {
  while (!text.empty() && (text.front() == ' ' || text.front() == '\t')) text.remove_prefix(1);
  while (!text.empty() && (text.back() == ' ' || text.back() == '\t')) text.remove_suffix(1);
  return text;
}

int hex_value(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

// false on a malformed escape.
bool percent_decode(std::string_view in, std::string& out, bool plus_as_space) {
  out.clear();
  out.reserve(in.size());
  for (std::size_t i = 0; i < in.size(); ++i) {
    const char c = in[i];
    if (c == '%') {
      if (i + 2 >= in.size()) return false;
      const int hi = hex_value(in[i + 1]);
      const int lo = hex_value(in[i + 2]);
      if (hi < 0 || lo < 0) return false;
      out += static_cast<char>(hi * 16 + lo);
      i += 2;
    } else if (c == '+' && plus_as_space) {
      out += ' ';
    } else {
      out += c;
    }
  }
  return true;
}

std::map<std::string, std::string> parse_query(std::string_view query) {
  std::map<std::string, std::string> out;
  std::size_t count = 0;
  while (!query.empty() && count < kMaxQueryParams) {
    const std::size_t amp = query.find('&');
    const std::string_view pair = query.substr(0, amp);
    query = amp == std::string_view::npos ? std::string_view{} : query.substr(amp + 1);
    if (pair.empty()) continue;
    ++count;
    const std::size_t eq = pair.find('=');
    std::string key;
    std::string value;
    if (!percent_decode(pair.substr(0, eq), key, true)) continue;
    if (eq != std::string_view::npos && !percent_decode(pair.substr(eq + 1), value, true)) continue;
    out.emplace(std::move(key), std::move(value));  // the first of repeated keys wins
  }
  return out;
}

// The file a static request may read, relative to web_root, or nullopt for anything that could
// leave it or is not plainly a file name: malformed escapes, NUL and control characters,
// backslashes, empty segments ("//etc/passwd"), and any segment starting with '.' (".", "..",
// hidden files), all checked after percent-decoding ("%2e%2e%2f"). Decoding happens once, so
// "%252e" stays the literal name "%2e". A trailing '/' means its index.html.
std::optional<std::string> safe_relative_path(std::string_view raw_path) {
  std::string decoded;
  if (!percent_decode(raw_path, decoded, false)) return std::nullopt;
  if (decoded.empty() || decoded.front() != '/' || decoded.size() > 1024) return std::nullopt;
  std::string relative;
  bool directory = false;
  std::size_t pos = 1;
  while (pos <= decoded.size()) {
    std::size_t end = decoded.find('/', pos);
    if (end == std::string::npos) end = decoded.size();
    const std::string_view segment(decoded.data() + pos, end - pos);
    if (segment.empty()) {
      if (end != decoded.size()) return std::nullopt;
      directory = true;
      break;
    }
    if (segment.front() == '.') return std::nullopt;
    for (const char c : segment) {
      const auto byte = static_cast<unsigned char>(c);
      if (byte < 0x20 || byte == 0x7F || c == '\\' || c == ':') return std::nullopt;
    }
    if (!relative.empty()) relative += '/';
    relative += segment;
    pos = end + 1;
  }
  if (relative.empty() || directory) relative += relative.empty() ? "index.html" : "/index.html";
  return relative;
}

std::string_view mime_type(std::string_view path) {
  const std::size_t dot = path.rfind('.');
  const std::string ext = dot == std::string_view::npos ? std::string() : lower(path.substr(dot + 1));
  static const std::pair<std::string_view, std::string_view> kTypes[] = {
      {"html", "text/html; charset=utf-8"},
      {"htm", "text/html; charset=utf-8"},
      {"css", "text/css; charset=utf-8"},
      {"js", "text/javascript; charset=utf-8"},
      {"mjs", "text/javascript; charset=utf-8"},
      {"json", "application/json"},
      {"map", "application/json"},
      {"txt", "text/plain; charset=utf-8"},
      {"csv", "text/csv; charset=utf-8"},
      {"svg", "image/svg+xml"},
      {"png", "image/png"},
      {"jpg", "image/jpeg"},
      {"jpeg", "image/jpeg"},
      {"gif", "image/gif"},
      {"ico", "image/x-icon"},
      {"webp", "image/webp"},
      {"wasm", "application/wasm"},
      {"woff", "font/woff"},
      {"woff2", "font/woff2"},
      {"ttf", "font/ttf"},
  };
  for (const auto& [extension, type] : kTypes)
    if (ext == extension) return type;
  return "application/octet-stream";
}

bool is_json_content_type(std::string_view value) {
  const std::size_t semicolon = value.find(';');
  return iequals(trim(value.substr(0, semicolon)), "application/json");
}

std::pair<std::string, std::string> split_target(std::string_view target) {
  const std::size_t q = target.find('?');
  if (q == std::string_view::npos) return {std::string(target), std::string()};
  return {std::string(target.substr(0, q)), std::string(target.substr(q + 1))};
}

// ---------------------------------------------------------------------------------------------
// Replies and routes

struct Reply {
  unsigned status = 200;
  std::string content_type = "application/json";
  std::string body;
  std::vector<std::pair<std::string, std::string>> headers;
  bool close = false;  // close the connection after it (the request was not fully read)
};

Reply json_reply(unsigned status, const Json& body) {
  Reply reply;
  reply.status = status;
  reply.body = dump(body);
  reply.headers.emplace_back("Cache-Control", "no-store");
  return reply;
}

Reply result_reply(const ApiResult& result) {
  const bool valid = result.status >= 100 && result.status <= 599;
  return json_reply(valid ? static_cast<unsigned>(result.status) : 500u, result.body);
}

Reply error_reply(unsigned status, std::string code, std::string message, Json details = Json::object()) {
  return result_reply(api_error(static_cast<int>(status), std::move(code), std::move(message), std::move(details)));
}

enum class Route {
  kNone,
  kHealth,
  kState,
  kConfig,
  kGains,
  kStability,
  kWorkspace,
  kEstimator,
  kTarget,
  kTrials,
  kTrial,
  kTrialStop,
  kSamplesCsv,
  kSamplesJson,
  kPlot,
  kDisturbance,
  kEstop,
  kEstopReset,
};

struct RouteMatch {
  Route route = Route::kNone;
  std::int64_t id = 0;  // trial routes
};

RouteMatch match_api(std::string_view path) {
  static const std::pair<std::string_view, Route> kFixed[] = {
      {"/api/health", Route::kHealth},       {"/api/state", Route::kState},
      {"/api/config", Route::kConfig},       {"/api/gains", Route::kGains},
      {"/api/stability", Route::kStability}, {"/api/estimator", Route::kEstimator},
      {"/api/target", Route::kTarget},       {"/api/trials", Route::kTrials},
      {"/api/disturbance", Route::kDisturbance}, {"/api/estop", Route::kEstop},
      {"/api/estop/reset", Route::kEstopReset}, {"/api/workspace", Route::kWorkspace},
  };
  for (const auto& [fixed, route] : kFixed)
    if (path == fixed) return {route, 0};
  constexpr std::string_view kTrialPrefix = "/api/trials/";
  if (!path.starts_with(kTrialPrefix)) return {};
  const std::string_view rest = path.substr(kTrialPrefix.size());
  const std::size_t slash = rest.find('/');
  const std::string_view id_text = rest.substr(0, slash);
  if (id_text.empty() || id_text.size() > 18) return {};
  std::int64_t id = 0;
  for (const char c : id_text) {
    if (c < '0' || c > '9') return {};
    id = id * 10 + (c - '0');
  }
  if (slash == std::string_view::npos) return {Route::kTrial, id};
  const std::string_view tail = rest.substr(slash + 1);
  if (tail == "stop") return {Route::kTrialStop, id};
  if (tail == "samples.csv") return {Route::kSamplesCsv, id};
  if (tail == "samples.json") return {Route::kSamplesJson, id};
  if (tail == "plot.png") return {Route::kPlot, id};
  return {};
}

const char* allowed_methods(Route route) {
  switch (route) {
    case Route::kGains:
    case Route::kEstimator: return "PUT";
    case Route::kTarget:
    case Route::kTrialStop:
    case Route::kDisturbance:
    case Route::kEstop:
    case Route::kEstopReset: return "POST";
    case Route::kTrials: return "GET, POST";
    case Route::kTrial: return "GET, DELETE";
    default: return "GET";
  }
}

bool method_allowed(Route route, http::verb method) {
  switch (route) {
    case Route::kGains:
    case Route::kEstimator: return method == http::verb::put;
    case Route::kTarget:
    case Route::kTrialStop:
    case Route::kDisturbance:
    case Route::kEstop:
    case Route::kEstopReset: return method == http::verb::post;
    case Route::kTrials: return method == http::verb::get || method == http::verb::post;
    case Route::kTrial: return method == http::verb::get || method == http::verb::delete_;
    default: return method == http::verb::get;
  }
}

// Requests the lease holder alone may make (SPEC §5); POST /api/estop is never one of them.
bool is_control(Route route, http::verb method) {
  switch (route) {
    case Route::kGains:
    case Route::kEstimator:
    case Route::kTarget:
    case Route::kTrialStop:
    case Route::kDisturbance:
    case Route::kEstopReset: return true;
    case Route::kTrials: return method == http::verb::post;
    default: return false;
  }
}

bool changes_state(http::verb method) {
  return method == http::verb::post || method == http::verb::put || method == http::verb::delete_ ||
         method == http::verb::patch;
}

ApiResult lease_held_error(const std::string& holder) {
  Json details = Json::object();
  details["holder"] = holder;
  return api_error(409, "lease_held", "another operator (" + holder + ") holds the control lease", std::move(details));
}

// Expected ends of a connection, not worth a log line.
bool is_expected_close(const beast::error_code& ec) {
  return ec == net::error::operation_aborted || ec == websocket::error::closed ||
         ec == http::error::end_of_stream || ec == http::error::partial_message ||
         ec == beast::error::timeout || ec == net::error::eof || ec == net::error::connection_reset ||
         ec == net::error::broken_pipe || ec == net::error::not_connected || ec == net::error::bad_descriptor;
}

class WsSession;

// Relays Api events to a server that may be gone: the callback given to Api::on_event owns this.
class EventRelay;

// ---------------------------------------------------------------------------------------------
// What every session shares: options, access checks, limits, the WebSocket registry and lease.
class ServerCore {
 public:
  ServerCore(Api& api, HttpServerOptions options);
  ~ServerCore();
  ServerCore(const ServerCore&) = delete;
  ServerCore& operator=(const ServerCore&) = delete;

  tcp::endpoint start();
  void stop();
  HttpServerStats stats() const;
  std::string metrics_text() const;
  std::string dashboard_url() const;

  Api& api() { return api_; }
  const HttpServerOptions& options() const { return options_; }
  bool stopping() const { return stopping_.load(std::memory_order_acquire); }
  void log(std::string_view line) const;
  void fail(const beast::error_code& ec, const char* what) const;

  bool token_matches(std::string_view given) const;
  bool authorized(const Request& req, const std::map<std::string, std::string>* query) const;
  bool origin_allowed(const Request& req) const;

  void connection_opened() { connections_.fetch_add(1); }
  void connection_closed() { connections_.fetch_sub(1); }
  bool try_open_ws();
  void ws_closed() { ws_clients_.fetch_sub(1); }
  bool try_begin_download();
  void end_download() { downloads_.fetch_sub(1); }
  void count_request() { http_requests_.fetch_add(1, std::memory_order_relaxed); }
  template <class F>
  void run_work(F&& work) {
    net::post(*work_pool_, std::forward<F>(work));
  }
  template <class F>
  void run_export(F&& work) {
    net::post(*export_pool_, std::forward<F>(work));
  }

  std::uint64_t next_client_id() { return next_client_id_.fetch_add(1); }
  void add_ws(std::uint64_t id, std::weak_ptr<WsSession> session);
  void remove_ws(std::uint64_t id);

  struct LeaseOutcome {
    bool granted = false;
    std::string holder;
    std::string key;  // granted: the key that lets the holder's HTTP requests through
  };
  // Grants the lease to id unless someone else holds it; tells the other clients.
  LeaseOutcome acquire_lease(std::uint64_t id, const std::string& name);
  // Ends id's lease and tells every client; false if id did not hold it.
  bool release_lease(std::uint64_t id);
  // The holder's name if someone other than requester holds the lease. An HTTP request that
  // carries the holder's key (header X-Softarm-Lease) acts for the holder.
  std::optional<std::string> lease_blocker(std::optional<std::uint64_t> requester, std::string_view key = {}) const;
  Json lease_holder_json() const;

  void broadcast_event(const Json& event);

  std::atomic<std::uint64_t> states_sent{0};
  std::atomic<std::uint64_t> states_replaced{0};
  std::atomic<std::uint64_t> dropped_stalled{0};
  std::atomic<std::uint64_t> dropped_overflow{0};

 private:
  void do_accept();
  void on_accept(beast::error_code ec, tcp::socket socket);
  void schedule_state_tick();
  void on_state_tick(beast::error_code ec);
  std::vector<std::shared_ptr<WsSession>> ws_snapshot() const;
  // Posts msg to every client but except, in the order of calls (hub_mutex_ held by the caller);
  // the sessions are handed back so they are released after the lock.
  void post_to_all_locked(const std::shared_ptr<const std::string>& msg, std::optional<std::uint64_t> except,
                          std::vector<std::shared_ptr<WsSession>>& keep);

  Api& api_;
  const HttpServerOptions options_;
  std::shared_ptr<EventRelay> relay_;

  std::mutex lifecycle_mutex_;
  bool started_ = false;
  bool stopped_ = false;
  std::atomic<bool> stopping_{false};
  std::optional<net::io_context> ioc_;
  std::optional<net::thread_pool> work_pool_;
  std::optional<net::thread_pool> export_pool_;
  std::optional<tcp::acceptor> acceptor_;
  std::optional<net::steady_timer> accept_retry_timer_;
  std::optional<net::steady_timer> state_timer_;
  std::chrono::steady_clock::duration state_period_{};
  std::chrono::steady_clock::time_point next_tick_{};
  std::vector<std::thread> threads_;
  tcp::endpoint bound_;
  std::vector<std::string> own_origins_;  // lower case

  mutable std::mutex hub_mutex_;
  std::map<std::uint64_t, std::weak_ptr<WsSession>> ws_sessions_;
  std::optional<std::uint64_t> lease_holder_;
  std::string lease_holder_name_;
  std::string lease_key_;

  std::atomic<std::uint64_t> next_client_id_{1};
  std::atomic<std::size_t> connections_{0};
  std::atomic<std::size_t> ws_clients_{0};
  std::atomic<std::size_t> downloads_{0};
  std::atomic<std::uint64_t> http_requests_{0};
};

class EventRelay {
 public:
  explicit EventRelay(ServerCore* core) : core_(core) {}
  void deliver(const Json& event) {
    std::lock_guard lock(mutex_);
    if (core_) core_->broadcast_event(event);
  }
  void detach() {
    std::lock_guard lock(mutex_);
    core_ = nullptr;
  }

 private:
  std::mutex mutex_;
  ServerCore* core_;
};

// ---------------------------------------------------------------------------------------------
// One WebSocket client. Everything but offer_* and close runs on its strand.
class WsSession : public std::enable_shared_from_this<WsSession> {
 public:
  WsSession(ServerCore& core, tcp::socket&& socket)
      : core_(core),
        ws_(std::move(socket)),
        id_(core.next_client_id()),
        name_("client-" + std::to_string(id_)),
        stall_timer_(ws_.get_executor()),
        lease_timer_(ws_.get_executor()) {
    core_.connection_opened();
  }

  ~WsSession() {
    core_.remove_ws(id_);
    core_.ws_closed();
    core_.connection_closed();
  }

  // The ws slot (ServerCore::try_open_ws) is taken; on the connection's strand.
  void run(const Request& req) {
    beast::get_lowest_layer(ws_).expires_never();  // the websocket timeouts below take over
    if (core_.options().ws_send_buffer_bytes > 0) {
      beast::error_code ignored;
      beast::get_lowest_layer(ws_).socket().set_option(
          net::socket_base::send_buffer_size(core_.options().ws_send_buffer_bytes), ignored);
    }
    websocket::stream_base::timeout timeouts{};
    timeouts.handshake_timeout = kWsHandshakeTimeout;
    timeouts.idle_timeout = kWsIdleTimeout;
    timeouts.keep_alive_pings = true;
    ws_.set_option(timeouts);
    ws_.set_option(websocket::stream_base::decorator(
        [](websocket::response_type& res) { res.set(http::field::server, kServerName); }));
    ws_.read_message_max(core_.options().ws_message_limit);
    ws_.async_accept(req, beast::bind_front_handler(&WsSession::on_accept, shared_from_this()));
  }

  // From any thread: the newest state replaces an unsent one.
  void offer_state(std::shared_ptr<const std::string> message) {
    net::post(ws_.get_executor(), [self = shared_from_this(), message = std::move(message)]() mutable {
      self->queue(std::move(message), true);
    });
  }

  // From any thread: kept in order; a full queue drops the client.
  void offer_event(std::shared_ptr<const std::string> message) {
    net::post(ws_.get_executor(), [self = shared_from_this(), message = std::move(message)]() mutable {
      self->queue(std::move(message), false);
    });
  }

  void close() {
    net::post(ws_.get_executor(), [self = shared_from_this()] { self->finish({}, nullptr); });
  }

 private:
  struct Outgoing {
    std::shared_ptr<const std::string> message;
    bool is_state = false;
  };

  void on_accept(beast::error_code ec) {
    if (ec) return finish(ec, "websocket accept");
    Json hello = Json::object();
    hello["type"] = "hello";
    hello["client"] = name_;
    try {
      hello["config"] = core_.api().config();
      hello["state"] = core_.api().state();
    } catch (const std::exception& e) {
      core_.log(std::string("websocket hello: ") + e.what());
      return finish({}, nullptr);
    }
    Json lease = Json::object();
    lease["holder"] = core_.lease_holder_json();
    lease["timeout_s"] = std::chrono::duration<double>(core_.options().lease_timeout).count();
    hello["lease"] = std::move(lease);
    queue(std::make_shared<const std::string>(dump(hello)), false);
    core_.add_ws(id_, weak_from_this());
    do_read();
  }

  void do_read() {
    ws_.async_read(buffer_, beast::bind_front_handler(&WsSession::on_read, shared_from_this()));
  }

  void on_read(beast::error_code ec, std::size_t) {
    if (ec) return finish(ec, "websocket read");
    if (holds_lease_) arm_lease_timer();  // any message keeps the lease
    const std::string text = beast::buffers_to_string(buffer_.data());
    buffer_.consume(buffer_.size());
    if (ws_.got_text()) {
      handle(text);
    } else {
      reply_error(nullptr, nullptr, api_error(400, "bad_request", "send JSON in text messages"));
    }
    if (!closed_) do_read();
  }

  void handle(std::string_view text) {
    Parsed<Json> json = parse_json(text);
    if (!json) return reply_error(nullptr, nullptr, json.error());
    const Json id = client_message_id(json.value());
    Parsed<ClientMessage> parsed = parse_client_message(json.value());
    if (!parsed) {
      const auto type = json.value().is_object() ? json.value().find("type") : json.value().end();
      const Json request =
          json.value().is_object() && type != json.value().end() && type->is_string() ? *type : Json(nullptr);
      return reply_error(id, request, parsed.error());
    }
    const ClientMessage& message = parsed.value();
    const char* request = to_string(message.type);
    switch (message.type) {
      case ClientMessageType::kPing: return reply_ack(message.id, request, Json::object());
      case ClientMessageType::kAcquire: {
        const ServerCore::LeaseOutcome outcome = core_.acquire_lease(id_, name_);
        if (outcome.granted) {
          holds_lease_ = true;
          arm_lease_timer();
        }
        Json reply = Json::object();
        reply["type"] = "lease";
        reply["id"] = message.id;
        reply["granted"] = outcome.granted;
        reply["holder"] = outcome.holder;
        if (outcome.granted) reply["key"] = outcome.key;
        reply["timeout_s"] = std::chrono::duration<double>(core_.options().lease_timeout).count();
        return send(reply);
      }
      case ClientMessageType::kRelease: {
        if (holds_lease_) {
          holds_lease_ = false;
          lease_timer_.cancel();
          core_.release_lease(id_);
        }
        return reply_ack(message.id, request, Json::object());
      }
      case ClientMessageType::kTarget:
      case ClientMessageType::kEstimator: {
        if (const auto holder = core_.lease_blocker(id_)) return reply_error(message.id, request, lease_held_error(*holder));
        ApiResult result;
        try {
          result = message.type == ClientMessageType::kTarget ? core_.api().post_target(message.target)
                                                              : core_.api().put_estimator(message.estimator);
        } catch (const std::exception& e) {
          core_.log(std::string("websocket ") + request + ": " + e.what());
          result = api_error(500, "internal_error", e.what());
        }
        if (result.status >= 400) return reply_error(message.id, request, result);
        return reply_ack(message.id, request, result.body);
      }
    }
  }

  void reply_ack(const Json& id, const char* request, const Json& result) {
    Json reply = Json::object();
    reply["type"] = "ack";
    reply["id"] = id;
    reply["request"] = request;
    if (result.is_object() && !result.empty()) reply["result"] = result;
    send(reply);
  }

  void reply_error(const Json& id, const Json& request, const ApiResult& result) {
    Json reply = Json::object();
    reply["type"] = "error";
    reply["id"] = id;
    reply["request"] = request;
    const auto error = result.body.find("error");
    reply["error"] = error != result.body.end() ? *error : result.body;
    send(reply);
  }

  void send(const Json& message) { queue(std::make_shared<const std::string>(dump(message)), false); }

  void queue(std::shared_ptr<const std::string> message, bool is_state) {
    if (closed_) return;
    if (is_state) {
      for (Outgoing& entry : queue_) {
        if (entry.is_state) {
          entry.message = std::move(message);
          core_.states_replaced.fetch_add(1, std::memory_order_relaxed);
          return;
        }
      }
      queue_.push_back({std::move(message), true});
    } else {
      if (ordered_queued_ >= core_.options().ws_queue_limit) {
        core_.dropped_overflow.fetch_add(1, std::memory_order_relaxed);
        core_.log(name_ + " dropped: more than " + std::to_string(core_.options().ws_queue_limit) +
                  " messages waiting");
        return finish({}, nullptr);
      }
      queue_.push_back({std::move(message), false});
      ++ordered_queued_;
    }
    if (!writing_) do_write();
  }

  void do_write() {
    if (closed_ || queue_.empty()) return;
    in_flight_ = std::move(queue_.front());
    queue_.pop_front();
    if (!in_flight_.is_state) --ordered_queued_;
    writing_ = true;
    ++write_generation_;
    stall_timer_.expires_after(core_.options().ws_stall_timeout);
    stall_timer_.async_wait(beast::bind_front_handler(&WsSession::on_stall, shared_from_this(), write_generation_));
    ws_.text(true);
    ws_.async_write(net::buffer(*in_flight_.message),
                    beast::bind_front_handler(&WsSession::on_write, shared_from_this()));
  }

  void on_write(beast::error_code ec, std::size_t) {
    writing_ = false;
    stall_timer_.cancel();
    if (ec) return finish(ec, "websocket write");
    if (in_flight_.is_state) core_.states_sent.fetch_add(1, std::memory_order_relaxed);
    in_flight_ = {};
    do_write();
  }

  void on_stall(std::uint64_t generation, beast::error_code ec) {
    if (ec || closed_ || !writing_ || generation != write_generation_) return;
    core_.dropped_stalled.fetch_add(1, std::memory_order_relaxed);
    core_.log(name_ + " dropped: not reading for " + std::to_string(core_.options().ws_stall_timeout.count()) + " ms");
    finish({}, nullptr);
  }

  void arm_lease_timer() {
    lease_timer_.expires_after(core_.options().lease_timeout);
    lease_timer_.async_wait(
        beast::bind_front_handler(&WsSession::on_lease_timeout, shared_from_this(), ++lease_generation_));
  }

  void on_lease_timeout(std::uint64_t generation, beast::error_code ec) {
    if (ec || closed_ || !holds_lease_ || generation != lease_generation_) return;
    holds_lease_ = false;
    core_.release_lease(id_);
  }

  // Once: leave the registry, give up the lease, close the socket (pending operations end
  // with operation_aborted). A client that is dropped gets no close frame: it is not reading.
  void finish(beast::error_code ec, const char* what) {
    if (ec && what) core_.fail(ec, what);
    if (closed_) return;
    closed_ = true;
    stall_timer_.cancel();
    lease_timer_.cancel();
    queue_.clear();
    core_.remove_ws(id_);
    if (holds_lease_) {
      holds_lease_ = false;
      core_.release_lease(id_);
    }
    beast::get_lowest_layer(ws_).close();
  }

  ServerCore& core_;
  websocket::stream<beast::tcp_stream> ws_;
  const std::uint64_t id_;
  const std::string name_;
  beast::flat_buffer buffer_;
  std::deque<Outgoing> queue_;  // at most one state, plus up to ws_queue_limit others
  std::size_t ordered_queued_ = 0;
  Outgoing in_flight_;
  bool writing_ = false;
  bool closed_ = false;
  std::uint64_t write_generation_ = 0;
  net::steady_timer stall_timer_;
  bool holds_lease_ = false;
  std::uint64_t lease_generation_ = 0;
  net::steady_timer lease_timer_;
};

// ---------------------------------------------------------------------------------------------
// One HTTP connection: read a request, answer it, read the next. Runs on its strand; Api calls
// run on the work pool and sample exports on an export thread.
class HttpSession : public std::enable_shared_from_this<HttpSession> {
 public:
  HttpSession(ServerCore& core, tcp::socket&& socket) : core_(core), stream_(std::move(socket)) {
    core_.connection_opened();
  }
  ~HttpSession() { core_.connection_closed(); }

  void run() {
    net::dispatch(stream_.get_executor(), beast::bind_front_handler(&HttpSession::do_read, shared_from_this()));
  }

 private:
  struct StreamPart {
    bool header = false;                  // the response header comes first
    std::shared_ptr<std::string> data;    // one chunk
    bool last = false;                    // then the last chunk
    std::shared_ptr<std::promise<beast::error_code>> done;
  };

  void do_read() {
    parser_.emplace();
    parser_->header_limit(kHeaderLimit);
    parser_->body_limit(core_.options().body_limit);
    stream_.expires_after(core_.options().http_timeout);
    http::async_read(stream_, buffer_, *parser_, beast::bind_front_handler(&HttpSession::on_read, shared_from_this()));
  }

  void on_read(beast::error_code ec, std::size_t) {
    if (ec == http::error::end_of_stream) return do_close();
    version_ = 11;
    keep_alive_ = false;
    head_ = false;
    if (ec == http::error::body_limit) {
      core_.count_request();
      if (parser_->is_header_done()) version_ = parser_->get().version();
      Reply reply = error_reply(413, "body_too_large",
                                "the body is larger than " + std::to_string(core_.options().body_limit) + " bytes");
      reply.close = true;
      return send(std::move(reply));
    }
    if (ec == http::error::header_limit) {
      Reply reply = error_reply(431, "header_too_large", "request header fields too large");
      reply.close = true;
      return send(std::move(reply));
    }
    if (ec) {
      if (ec.category() == beast::http::make_error_code(http::error::bad_target).category() &&
          ec != http::error::partial_message) {
        Reply reply = error_reply(400, "bad_request", "malformed HTTP request: " + ec.message());
        reply.close = true;
        return send(std::move(reply));
      }
      return core_.fail(ec, "http read");
    }
    core_.count_request();
    handle(parser_->release());
  }

  void handle(Request req) {
    version_ = req.version();
    keep_alive_ = req.keep_alive();
    head_ = req.method() == http::verb::head;
    const auto [path, query] = split_target(req.target());
    if (path.empty() || path.front() != '/')
      return send(error_reply(400, "bad_request", "the request target must be an absolute path"));
    if (path == "/ws") return handle_ws(std::move(req), query);
    if (path == "/metrics") return handle_metrics(req);
    if (path == "/api" || path.starts_with("/api/")) return handle_api(std::move(req), path, query);
    return handle_static(req, path, query);
  }

  Reply unauthorized() {
    Reply reply = error_reply(401, "unauthorized", "a valid token is needed (Authorization: Bearer, cookie " +
                                                       std::string(kTokenCookie) + ", or ?token= on /ws)");
    reply.headers.emplace_back("WWW-Authenticate", "Bearer realm=\"softarm\"");
    return reply;
  }

  Reply method_not_allowed(const Request& req, const std::string& path, const char* allow) {
    Reply reply = error_reply(405, "method_not_allowed",
                              "method " + std::string(req.method_string()) + " is not allowed on " + path +
                                  " (allowed: " + allow + ")");
    reply.headers.emplace_back("Allow", allow);
    return reply;
  }

  Reply forbidden_origin() {
    return error_reply(403, "forbidden_origin", "requests from another origin are refused");
  }

  void handle_ws(Request req, const std::string& query) {
    const auto query_map = parse_query(query);
    if (!core_.authorized(req, &query_map)) return send(unauthorized());
    if (!websocket::is_upgrade(req)) {
      if (req.method() != http::verb::get) return send(method_not_allowed(req, "/ws", "GET"));
      Reply reply = error_reply(426, "upgrade_required", "/ws speaks WebSocket");
      reply.headers.emplace_back("Upgrade", "websocket");
      return send(std::move(reply));
    }
    if (!core_.origin_allowed(req)) return send(forbidden_origin());
    if (!core_.try_open_ws()) return send(error_reply(503, "too_many_clients", "too many WebSocket clients"));
    std::make_shared<WsSession>(core_, stream_.release_socket())->run(req);
  }

  void handle_metrics(const Request& req) {
    if (!core_.authorized(req, nullptr)) return send(unauthorized());
    if (req.method() != http::verb::get) return send(method_not_allowed(req, "/metrics", "GET"));
    ServerCore* core = &core_;
    run_job([core] {
      Reply reply;
      reply.content_type = "text/plain; version=0.0.4; charset=utf-8";
      reply.body = core->api().metrics_text();
      if (!reply.body.empty() && reply.body.back() != '\n') reply.body += '\n';
      reply.body += core->metrics_text();
      return reply;
    });
  }

  void handle_api(Request req, const std::string& path, const std::string& query) {
    const RouteMatch match = match_api(path);
    ServerCore* core = &core_;
    if (match.route == Route::kHealth) {
      if (req.method() != http::verb::get) return send(method_not_allowed(req, path, "GET"));
      return run_job([core] { return json_reply(200, core->api().health()); });
    }
    if (!core_.authorized(req, nullptr)) return send(unauthorized());
    if (match.route == Route::kNone)
      return send(error_reply(404, "not_found", "no route " + std::string(req.method_string()) + " " + path));
    if (!method_allowed(match.route, req.method()))
      return send(method_not_allowed(req, path, allowed_methods(match.route)));
    if (changes_state(req.method()) && !core_.origin_allowed(req)) return send(forbidden_origin());
    if (is_control(match.route, req.method())) {
      const auto key = req.find("X-Softarm-Lease");
      const std::string_view lease_key = key == req.end() ? std::string_view() : std::string_view(key->value().data(), key->value().size());
      if (const auto holder = core_.lease_blocker(std::nullopt, lease_key)) return send(result_reply(lease_held_error(*holder)));
    }

    const bool has_body = match.route == Route::kGains || match.route == Route::kEstimator ||
                          match.route == Route::kTarget || match.route == Route::kDisturbance ||
                          (match.route == Route::kTrials && req.method() == http::verb::post);
    Json body;
    if (has_body) {
      if (!is_json_content_type(req[http::field::content_type]))
        return send(error_reply(415, "unsupported_media_type", "the body must be application/json"));
      Parsed<Json> json = parse_json(req.body());
      if (!json) return send(result_reply(json.error()));
      body = std::move(json.value());
    }

    const std::int64_t id = match.id;
    switch (match.route) {
      case Route::kState: return run_job([core] { return json_reply(200, core->api().state()); });
      case Route::kConfig: return run_job([core] { return json_reply(200, core->api().config()); });
      case Route::kStability: {
        // ?kp=..&km=..: the report for proposed gains (a dry run of PUT /api/gains).
        GainsRequest proposed;
        for (const auto& [key, value] : parse_query(query)) {
          if (key == "token") continue;
          const std::optional<std::string> name = gain_name(key);
          if (!name)
            return send(error_reply(400, "bad_request", "unknown query parameter '" + key + "' (gains: kp, km, kv, alpha, ki or kI)"));
          char* end = nullptr;
          const double number = std::strtod(value.c_str(), &end);
          if (value.empty() || end != value.c_str() + value.size() || !std::isfinite(number))
            return send(error_reply(422, "invalid_value", key + " must be a finite number, not '" + value + "'"));
          proposed.gains[*name] = number;
        }
        if (proposed.gains.empty()) return run_job([core] { return json_reply(200, core->api().stability()); });
        return run_job([core, proposed] { return result_reply(core->api().stability_of(proposed)); });
      }
      case Route::kWorkspace: return run_job([core] { return json_reply(200, core->api().workspace()); });
      case Route::kGains: {
        auto request = parse_gains_request(body);
        if (!request) return send(result_reply(request.error()));
        return run_job([core, r = request.value()] { return result_reply(core->api().put_gains(r)); });
      }
      case Route::kEstimator: {
        auto request = parse_estimator_request(body);
        if (!request) return send(result_reply(request.error()));
        return run_job([core, r = request.value()] { return result_reply(core->api().put_estimator(r)); });
      }
      case Route::kTarget: {
        auto request = parse_target_request(body);
        if (!request) return send(result_reply(request.error()));
        return run_job([core, r = request.value()] { return result_reply(core->api().post_target(r)); });
      }
      case Route::kTrials: {
        if (req.method() == http::verb::get) return run_job([core] { return result_reply(core->api().list_trials(TrialPage{})); });
        auto request = parse_trial_request(body);
        if (!request) return send(result_reply(request.error()));
        return run_job([core, r = request.value()] { return result_reply(core->api().post_trial(r)); });
      }
      case Route::kTrial:
        if (req.method() == http::verb::delete_)
          return run_job([core, id] { return result_reply(core->api().delete_trial(id)); });
        return run_job([core, id] { return result_reply(core->api().get_trial(id)); });
      case Route::kTrialStop: return run_job([core, id] { return result_reply(core->api().stop_trial(id)); });
      case Route::kSamplesCsv: return start_export(id, "csv");
      case Route::kSamplesJson: return start_export(id, "json");
      case Route::kPlot: {
        return run_job([core, id, q = parse_query(query)] {
          std::string png;
          const ApiResult result = core->api().plot_png(id, q, png);
          if (result.status >= 400) return result_reply(result);
          Reply reply;
          reply.content_type = "image/png";
          reply.body = std::move(png);
          reply.headers.emplace_back("Cache-Control", "no-store");
          return reply;
        });
      }
      case Route::kDisturbance: {
        auto request = parse_disturbance_request(body);
        if (!request) return send(result_reply(request.error()));
        return run_job([core, r = request.value()] { return result_reply(core->api().post_disturbance(r)); });
      }
      case Route::kEstop: return run_job([core] { return result_reply(core->api().post_estop()); });
      case Route::kEstopReset: return run_job([core] { return result_reply(core->api().post_estop_reset()); });
      case Route::kHealth:
      case Route::kNone: break;
    }
    send(error_reply(404, "not_found", "no route " + path));
  }

  void handle_static(const Request& req, const std::string& path, const std::string& query) {
    if (req.method() != http::verb::get && req.method() != http::verb::head)
      return send(method_not_allowed(req, path, "GET, HEAD"));
    const std::optional<std::string> relative = safe_relative_path(path);
    if (!relative) return send(error_reply(400, "bad_request", "refused path"));

    std::vector<std::pair<std::string, std::string>> headers;
    // A wrong token still gets the page (401, no cookie): it tells the user how to get a URL
    // with the right one, where a JSON error would leave them at a dead end.
    http::status status = http::status::ok;
    if (path == "/" && !query.empty()) {
      const auto query_map = parse_query(query);
      const auto token = query_map.find("token");
      if (token != query_map.end()) {
        if (!core_.token_matches(token->second)) {
          status = http::status::unauthorized;
        } else {
          headers.emplace_back("Set-Cookie", std::string(kTokenCookie) + "=" + token->second +
                                                            "; Path=/; HttpOnly; SameSite=Strict");
        }
        headers.emplace_back("Cache-Control", "no-store");
      }
    }
    // Keeps a token in the address bar out of Referer headers.
    headers.emplace_back("Referrer-Policy", "no-referrer");

    const std::filesystem::path& root = core_.options().web_root;
    if (root.empty()) return send(error_reply(404, "not_found", "no such file"));
    std::filesystem::path file = root / *relative;
    std::error_code fs_ec;
    if (std::filesystem::is_directory(file, fs_ec)) file /= "index.html";
    if (!std::filesystem::is_regular_file(file, fs_ec)) return send(error_reply(404, "not_found", "no such file"));

    beast::error_code ec;
    http::file_body::value_type body;
    body.open(file.c_str(), beast::file_mode::scan, ec);
    if (ec) return send(error_reply(404, "not_found", "no such file"));
    const std::uint64_t size = body.size();
    const std::string_view type = mime_type(file.native());

    auto decorate = [&](auto& res) {
      res.set(http::field::server, kServerName);
      res.set(http::field::content_type, type);
      res.set("X-Content-Type-Options", "nosniff");
      for (const auto& [name, value] : headers) res.set(name, value);
      if (res.find(http::field::cache_control) == res.end()) res.set(http::field::cache_control, "no-cache");
      res.content_length(size);
      res.keep_alive(keep_alive_);
    };
    if (head_) {
      auto res = std::make_shared<http::response<http::empty_body>>(status, version_);
      decorate(*res);
      return write(std::move(res));
    }
    auto res = std::make_shared<http::response<http::file_body>>(
        std::piecewise_construct, std::make_tuple(std::move(body)), std::make_tuple(status, version_));
    decorate(*res);
    write(std::move(res));
  }

  // Runs job (an Api call) on the work pool, then answers on this connection's strand.
  void run_job(std::function<Reply()> job) {
    core_.run_work([self = shared_from_this(), job = std::move(job)] {
      Reply reply;
      try {
        reply = job();
      } catch (const std::exception& e) {
        self->core_.log(std::string("api: ") + e.what());
        reply = error_reply(500, "internal_error", e.what());
      }
      net::post(self->stream_.get_executor(),
                [self, reply = std::move(reply)]() mutable { self->send(std::move(reply)); });
    });
  }

  void send(Reply reply) {
    auto decorate = [&](auto& res) {
      res.set(http::field::server, kServerName);
      res.set(http::field::content_type, reply.content_type);
      res.set("X-Content-Type-Options", "nosniff");
      for (auto& [name, value] : reply.headers) res.set(name, value);
      res.keep_alive(keep_alive_ && !reply.close);
    };
    const auto status = static_cast<http::status>(reply.status);
    if (head_) {
      auto res = std::make_shared<http::response<http::empty_body>>(status, version_);
      decorate(*res);
      res->content_length(reply.body.size());
      return write(std::move(res));
    }
    auto res = std::make_shared<http::response<http::string_body>>(status, version_);
    decorate(*res);
    res->body() = std::move(reply.body);
    res->prepare_payload();
    write(std::move(res));
  }

  template <class Message>
  void write(std::shared_ptr<Message> message) {
    const bool close = message->need_eof();
    stream_.expires_after(core_.options().http_timeout);
    http::async_write(stream_, *message,
                      [self = shared_from_this(), message, close](beast::error_code ec, std::size_t) {
                        self->on_write(close, ec);
                      });
  }

  void on_write(bool close, beast::error_code ec) {
    if (ec) return core_.fail(ec, "http write");
    if (close) return do_close();
    do_read();
  }

  // Sends FIN, then reads and drops what the client still sends (e.g. the rest of a refused
  // body, bounded in bytes and time) so the kernel does not answer it with a reset that would
  // destroy our response before the client read it.
  void do_close() {
    beast::error_code ec;
    stream_.socket().shutdown(tcp::socket::shutdown_send, ec);
    if (ec) return;
    drain_left_ = kDrainBytes;
    stream_.expires_after(kDrainTimeout);
    do_drain();
  }

  void do_drain() {
    stream_.async_read_some(net::buffer(drain_buffer_), [self = shared_from_this()](beast::error_code ec, std::size_t n) {
      if (ec || n >= self->drain_left_) return self->stream_.close();
      self->drain_left_ -= n;
      self->do_drain();
    });
  }

  // --- sample exports: chunked (HTTP/1.1) or until close (HTTP/1.0)

  void start_export(std::int64_t id, const char* format) {
    if (!core_.try_begin_download())
      return send(error_reply(503, "busy", "too many downloads at once; try again"));
    const bool csv = std::string_view(format) == "csv";
    chunked_ = version_ >= 11;
    export_response_.emplace(http::status::ok, version_);
    auto& res = *export_response_;
    res.set(http::field::server, kServerName);
    res.set(http::field::content_type, csv ? "text/csv; charset=utf-8" : "application/json");
    res.set(http::field::content_disposition,
            "attachment; filename=\"trial-" + std::to_string(id) + "." + format + "\"");
    res.set(http::field::cache_control, "no-store");
    res.keep_alive(chunked_ && keep_alive_);
    if (chunked_) res.chunked(true);
    export_serializer_.emplace(res);
    core_.run_export([self = shared_from_this(), id, format = std::string(format)] { self->export_samples(id, format); });
  }

  // On an export thread. Api::export_samples pushes text; it is gathered into chunks of about
  // kExportChunkBytes, one on the wire while the next fills (at most two in memory).
  void export_samples(std::int64_t id, const std::string& format) {
    struct Slot {
      ServerCore& core;
      ~Slot() { core.end_download(); }
    } slot{core_};
    std::string pending;
    std::optional<std::future<beast::error_code>> in_flight;
    bool header_sent = false;
    bool failed = false;
    auto wait_in_flight = [&] {
      if (in_flight) {
        if (wait(*in_flight)) failed = true;
        in_flight.reset();
      }
      return !failed;
    };
    auto flush = [&](bool last) {
      if (!wait_in_flight()) return false;
      auto data = std::make_shared<std::string>(std::move(pending));
      pending = std::string();
      in_flight = post_stream_part({!header_sent, std::move(data), last, nullptr});
      header_sent = true;
      return true;
    };

    ApiResult result;
    try {
      result = core_.api().export_samples(id, format, [&](std::string_view chunk) {
        if (failed || core_.stopping()) return false;
        if (pending.empty()) pending.reserve(kExportChunkBytes + chunk.size());
        pending.append(chunk);
        return pending.size() < kExportChunkBytes || flush(false);
      });
    } catch (const std::exception& e) {
      core_.log(std::string("export: ") + e.what());
      result = api_error(500, "internal_error", e.what());
    }

    auto self = shared_from_this();
    if (result.status < 400 && !failed) {
      const bool ok = flush(true) && wait_in_flight();
      net::post(stream_.get_executor(), [self, ok] { self->on_export_done(ok); });
    } else if (!header_sent) {
      net::post(stream_.get_executor(), [self, result] {
        self->export_serializer_.reset();
        self->export_response_.reset();
        self->send(result_reply(result));
      });
    } else {
      // The status line is gone: cut the transfer so the client sees it incomplete.
      wait_in_flight();
      net::post(stream_.get_executor(), [self] { self->on_export_done(false); });
    }
  }

  beast::error_code wait(std::future<beast::error_code>& future) {
    while (future.wait_for(50ms) != std::future_status::ready)
      if (core_.stopping()) return net::error::operation_aborted;
    try {
      return future.get();
    } catch (const std::future_error&) {
      return net::error::operation_aborted;
    }
  }

  std::future<beast::error_code> post_stream_part(StreamPart part) {
    part.done = std::make_shared<std::promise<beast::error_code>>();
    auto future = part.done->get_future();
    net::post(stream_.get_executor(),
              [self = shared_from_this(), part = std::move(part)]() mutable { self->write_stream_part(std::move(part)); });
    return future;
  }

  void write_stream_part(StreamPart part) {
    auto self = shared_from_this();
    stream_.expires_after(core_.options().http_timeout);
    auto next = [self](StreamPart rest) {
      return [self, rest = std::move(rest)](beast::error_code ec, std::size_t) mutable {
        if (ec) return rest.done->set_value(ec);
        self->write_stream_part(std::move(rest));
      };
    };
    if (part.header) {
      part.header = false;
      return http::async_write_header(stream_, *export_serializer_, next(std::move(part)));
    }
    if (part.data && !part.data->empty()) {
      std::shared_ptr<std::string> data = std::move(part.data);
      const net::const_buffer buffer = net::buffer(*data);
      auto handler = [inner = next(std::move(part)), data](beast::error_code ec, std::size_t n) mutable {
        inner(ec, n);
      };
      if (chunked_) return net::async_write(stream_, http::make_chunk(buffer), std::move(handler));
      return net::async_write(stream_, buffer, std::move(handler));
    }
    if (part.last && chunked_) {
      part.last = false;
      return net::async_write(stream_, http::make_chunk_last(), next(std::move(part)));
    }
    part.done->set_value({});
  }

  void on_export_done(bool ok) {
    export_serializer_.reset();
    export_response_.reset();
    if (!ok) return stream_.close();
    if (chunked_ && keep_alive_) return do_read();
    do_close();
  }

  ServerCore& core_;
  beast::tcp_stream stream_;
  beast::flat_buffer buffer_;
  std::optional<http::request_parser<http::string_body>> parser_;
  unsigned version_ = 11;
  bool keep_alive_ = true;
  bool head_ = false;
  std::size_t drain_left_ = 0;
  std::array<char, 4096> drain_buffer_{};
  bool chunked_ = true;
  std::optional<http::response<http::empty_body>> export_response_;
  std::optional<http::response_serializer<http::empty_body>> export_serializer_;
};

// ---------------------------------------------------------------------------------------------
// ServerCore

ServerCore::ServerCore(Api& api, HttpServerOptions options) : api_(api), options_(std::move(options)) {
  if (options_.token.empty()) throw std::invalid_argument("HttpServer: a token is required");
  // Unreserved URL characters only: the token goes verbatim into URLs, cookies and headers.
  for (const char c : options_.token) {
    if (!std::isalnum(static_cast<unsigned char>(c)) && c != '-' && c != '.' && c != '_' && c != '~')
      throw std::invalid_argument("HttpServer: the token may hold only A-Z a-z 0-9 - . _ ~");
  }
  if (!(options_.state_rate_hz > 0.0 && options_.state_rate_hz <= 1000.0))
    throw std::invalid_argument("HttpServer: state_rate_hz must be in (0, 1000]");
  if (options_.threads < 1 || options_.worker_threads < 1)
    throw std::invalid_argument("HttpServer: threads and worker_threads must be >= 1");
  if (options_.max_downloads < 1 || options_.ws_queue_limit < 1 || options_.max_ws_clients < 1 ||
      options_.max_connections < 1 || options_.body_limit < 1 || options_.ws_message_limit < 1)
    throw std::invalid_argument("HttpServer: every limit must be >= 1");
  if (options_.ws_stall_timeout <= std::chrono::milliseconds::zero() ||
      options_.lease_timeout <= std::chrono::milliseconds::zero() ||
      options_.http_timeout <= std::chrono::milliseconds::zero())
    throw std::invalid_argument("HttpServer: timeouts must be > 0");
  relay_ = std::make_shared<EventRelay>(this);
  api_.on_event([relay = relay_](const Json& event) { relay->deliver(event); });
}

ServerCore::~ServerCore() {
  stop();
  relay_->detach();
}

tcp::endpoint ServerCore::start() {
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

  work_pool_.emplace(static_cast<std::size_t>(options_.worker_threads));
  export_pool_.emplace(options_.max_downloads);
  accept_retry_timer_.emplace(acceptor_->get_executor());
  state_timer_.emplace(net::make_strand(*ioc_));
  state_period_ = std::chrono::duration_cast<std::chrono::steady_clock::duration>(
      std::chrono::duration<double>(1.0 / options_.state_rate_hz));
  next_tick_ = std::chrono::steady_clock::now();
  net::dispatch(acceptor_->get_executor(), [this] { do_accept(); });
  net::dispatch(state_timer_->get_executor(), [this] { schedule_state_tick(); });

  for (int i = 0; i < options_.threads; ++i) {
    threads_.emplace_back([this] {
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
void ServerCore::stop() {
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

  ioc_->stop();
  for (std::thread& thread : threads_) thread.join();
  threads_.clear();
  work_pool_->join();
  export_pool_->join();
  state_timer_.reset();
  accept_retry_timer_.reset();
  acceptor_.reset();
  ioc_.reset();
  work_pool_.reset();
  export_pool_.reset();
}

void ServerCore::do_accept() {
  acceptor_->async_accept(net::make_strand(*ioc_), beast::bind_front_handler(&ServerCore::on_accept, this));
}

void ServerCore::on_accept(beast::error_code ec, tcp::socket socket) {
  if (ec == net::error::operation_aborted || stopping()) return;
  if (ec) {
    fail(ec, "accept");
    accept_retry_timer_->expires_after(kAcceptRetry);
    accept_retry_timer_->async_wait([this](beast::error_code wait_ec) {
      if (!wait_ec && !stopping()) do_accept();
    });
    return;
  }
  beast::error_code ignored;
  socket.set_option(tcp::no_delay(true), ignored);
  if (connections_.load() >= options_.max_connections) {
    socket.close(ignored);
  } else {
    std::make_shared<HttpSession>(*this, std::move(socket))->run();
  }
  do_accept();
}

void ServerCore::schedule_state_tick() {
  const auto now = std::chrono::steady_clock::now();
  next_tick_ += state_period_;
  if (next_tick_ < now) next_tick_ = now + state_period_;  // behind by a whole period: skip it
  state_timer_->expires_at(next_tick_);
  state_timer_->async_wait(beast::bind_front_handler(&ServerCore::on_state_tick, this));
}

// One serialisation per tick, shared by every client.
void ServerCore::on_state_tick(beast::error_code ec) {
  if (ec || stopping()) return;
  const auto sessions = ws_snapshot();
  if (!sessions.empty()) {
    try {
      const auto message = std::make_shared<const std::string>(dump(api_.state()));
      for (const auto& session : sessions) session->offer_state(message);
    } catch (const std::exception& e) {
      log(std::string("state: ") + e.what());
    }
  }
  schedule_state_tick();
}

void ServerCore::log(std::string_view line) const {
  if (options_.log) {
    options_.log(line);
  } else {
    std::cerr << "softarm: http: " << line << '\n';
  }
}

void ServerCore::fail(const beast::error_code& ec, const char* what) const {
  if (is_expected_close(ec)) return;
  log(std::string(what) + ": " + ec.message());
}

// Compares every byte whatever the input, so timing does not tell how much of a guess was right.
bool ServerCore::token_matches(std::string_view given) const {
  const std::string& token = options_.token;
  unsigned diff = given.size() != token.size() ? 1u : 0u;
  for (std::size_t i = 0; i < token.size(); ++i) {
    const auto expected = static_cast<unsigned char>(token[i]);
    const auto actual = static_cast<unsigned char>(i < given.size() ? given[i] : 0);
    diff |= expected ^ actual;
  }
  return diff == 0;
}

bool ServerCore::authorized(const Request& req, const std::map<std::string, std::string>* query) const {
  const auto authorizations = req.equal_range(http::field::authorization);
  for (auto header = authorizations.first; header != authorizations.second; ++header) {
    const std::string_view value = trim(header->value());
    if (value.size() > 7 && iequals(value.substr(0, 7), "bearer ") && token_matches(trim(value.substr(7))))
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

bool ServerCore::origin_allowed(const Request& req) const {
  const auto header = req.find(http::field::origin);
  if (header == req.end()) return true;  // not a browser's cross-origin request
  const std::string origin = lower(trim(header->value()));
  return std::find(own_origins_.begin(), own_origins_.end(), origin) != own_origins_.end();
}

bool ServerCore::try_open_ws() {
  std::size_t current = ws_clients_.load();
  do {
    if (current >= options_.max_ws_clients) return false;
  } while (!ws_clients_.compare_exchange_weak(current, current + 1));
  return true;
}

bool ServerCore::try_begin_download() {
  std::size_t current = downloads_.load();
  do {
    if (current >= options_.max_downloads) return false;
  } while (!downloads_.compare_exchange_weak(current, current + 1));
  return true;
}

void ServerCore::add_ws(std::uint64_t id, std::weak_ptr<WsSession> session) {
  std::lock_guard lock(hub_mutex_);
  ws_sessions_[id] = std::move(session);
}

void ServerCore::remove_ws(std::uint64_t id) {
  std::lock_guard lock(hub_mutex_);
  ws_sessions_.erase(id);
}

std::vector<std::shared_ptr<WsSession>> ServerCore::ws_snapshot() const {
  std::vector<std::shared_ptr<WsSession>> out;
  std::lock_guard lock(hub_mutex_);
  out.reserve(ws_sessions_.size());
  for (const auto& [id, weak] : ws_sessions_)
    if (auto session = weak.lock()) out.push_back(std::move(session));
  return out;
}

void ServerCore::post_to_all_locked(const std::shared_ptr<const std::string>& msg,
                                    std::optional<std::uint64_t> except,
                                    std::vector<std::shared_ptr<WsSession>>& keep) {
  for (const auto& [id, weak] : ws_sessions_) {
    if (except && id == *except) continue;
    if (auto session = weak.lock()) {
      session->offer_event(msg);
      keep.push_back(std::move(session));
    }
  }
}

ServerCore::LeaseOutcome ServerCore::acquire_lease(std::uint64_t id, const std::string& name) {
  std::vector<std::shared_ptr<WsSession>> keep;
  std::lock_guard lock(hub_mutex_);
  if (lease_holder_ && *lease_holder_ != id) return {false, lease_holder_name_, {}};
  if (!lease_holder_) {
    lease_holder_ = id;
    lease_holder_name_ = name;
    lease_key_ = generate_token();
    Json event = Json::object();
    event["type"] = "lease";
    event["granted"] = false;  // to each recipient: not you
    event["holder"] = name;
    post_to_all_locked(std::make_shared<const std::string>(dump(event)), id, keep);
  }
  return {true, lease_holder_name_, lease_key_};
}

bool ServerCore::release_lease(std::uint64_t id) {
  std::vector<std::shared_ptr<WsSession>> keep;
  std::lock_guard lock(hub_mutex_);
  if (!lease_holder_ || *lease_holder_ != id) return false;
  lease_holder_.reset();
  lease_holder_name_.clear();
  lease_key_.clear();
  Json event = Json::object();
  event["type"] = "lease";
  event["granted"] = false;
  event["holder"] = nullptr;
  post_to_all_locked(std::make_shared<const std::string>(dump(event)), std::nullopt, keep);
  return true;
}

std::optional<std::string> ServerCore::lease_blocker(std::optional<std::uint64_t> requester, std::string_view key) const {
  std::lock_guard lock(hub_mutex_);
  if (!lease_holder_) return std::nullopt;
  if (requester && *requester == *lease_holder_) return std::nullopt;
  if (!key.empty() && key == lease_key_) return std::nullopt;
  return lease_holder_name_;
}

Json ServerCore::lease_holder_json() const {
  std::lock_guard lock(hub_mutex_);
  return lease_holder_ ? Json(lease_holder_name_) : Json(nullptr);
}

void ServerCore::broadcast_event(const Json& event) {
  const auto message = std::make_shared<const std::string>(dump(event));
  std::vector<std::shared_ptr<WsSession>> keep;
  std::lock_guard lock(hub_mutex_);
  post_to_all_locked(message, std::nullopt, keep);
}

HttpServerStats ServerCore::stats() const {
  HttpServerStats out;
  out.connections = connections_.load();
  out.ws_clients = ws_clients_.load();
  out.http_requests = http_requests_.load();
  out.ws_states_sent = states_sent.load();
  out.ws_states_replaced = states_replaced.load();
  out.ws_dropped_stalled = dropped_stalled.load();
  out.ws_dropped_overflow = dropped_overflow.load();
  out.lease_held = lease_blocker(std::nullopt).has_value();
  return out;
}

std::string ServerCore::metrics_text() const {
  const HttpServerStats s = stats();
  std::string out;
  auto metric = [&out](const char* name, const char* type, const char* help, const std::string& samples) {
    out += std::string("# HELP ") + name + " " + help + "\n# TYPE " + name + " " + type + "\n" + samples;
  };
  metric("softarm_http_connections", "gauge", "Open HTTP and WebSocket connections.",
         "softarm_http_connections " + std::to_string(s.connections) + "\n");
  metric("softarm_http_requests_total", "counter", "HTTP requests read.",
         "softarm_http_requests_total " + std::to_string(s.http_requests) + "\n");
  metric("softarm_ws_clients", "gauge", "WebSocket clients connected.",
         "softarm_ws_clients " + std::to_string(s.ws_clients) + "\n");
  metric("softarm_ws_states_sent_total", "counter", "State messages written to WebSocket clients.",
         "softarm_ws_states_sent_total " + std::to_string(s.ws_states_sent) + "\n");
  metric("softarm_ws_dropped_frames_total", "counter",
         "State messages replaced by a newer one before a slow client took them.",
         "softarm_ws_dropped_frames_total " + std::to_string(s.ws_states_replaced) + "\n");
  metric("softarm_ws_dropped_clients_total", "counter", "WebSocket clients dropped, by reason.",
         "softarm_ws_dropped_clients_total{reason=\"stalled\"} " + std::to_string(s.ws_dropped_stalled) +
             "\nsoftarm_ws_dropped_clients_total{reason=\"overflow\"} " + std::to_string(s.ws_dropped_overflow) +
             "\n");
  metric("softarm_lease_held", "gauge", "1 while an operator holds the control lease.",
         std::string("softarm_lease_held ") + (s.lease_held ? "1" : "0") + "\n");
  return out;
}

std::string ServerCore::dashboard_url() const {
  const net::ip::address address = bound_.address();
  std::string host = address.is_unspecified() ? "127.0.0.1" : address.to_string();
  if (address.is_v6() && !address.is_unspecified()) host = "[" + host + "]";
  return "http://" + host + ":" + std::to_string(bound_.port()) + "/?token=" + options_.token;
}

}  // namespace

// ---------------------------------------------------------------------------------------------

class HttpServer::Impl : public ServerCore {
 public:
  using ServerCore::ServerCore;
};

HttpServer::HttpServer(Api& api, Options options) : impl_(std::make_unique<Impl>(api, std::move(options))) {}

HttpServer::~HttpServer() { impl_->stop(); }

boost::asio::ip::tcp::endpoint HttpServer::start() { return impl_->start(); }

void HttpServer::stop() { impl_->stop(); }

HttpServerStats HttpServer::stats() const { return impl_->stats(); }

std::string HttpServer::metrics_text() const { return impl_->metrics_text(); }

std::string HttpServer::dashboard_url() const { return impl_->dashboard_url(); }

std::string generate_token() {
  std::random_device random;
  static constexpr char kHex[] = "0123456789abcdef";
  std::string token;
  for (int i = 0; i < 8; ++i) {
    const std::uint32_t word = random();
    for (int nibble = 0; nibble < 4; ++nibble) token += kHex[(word >> (4 * nibble)) & 0xF];
  }
  return token;
}

std::optional<std::pair<std::string, std::uint16_t>> parse_listen_address(std::string_view text) {
  std::string_view host;
  std::string_view port;
  if (text.starts_with("[")) {
    const std::size_t close = text.find(']');
    if (close == std::string_view::npos || close + 1 >= text.size() || text[close + 1] != ':') return std::nullopt;
    host = text.substr(1, close - 1);
    port = text.substr(close + 2);
  } else {
    const std::size_t colon = text.rfind(':');
    if (colon == std::string_view::npos) return std::nullopt;
    host = text.substr(0, colon);
    port = text.substr(colon + 1);
  }
  if (port.empty() || port.size() > 5) return std::nullopt;
  unsigned value = 0;
  for (const char c : port) {
    if (c < '0' || c > '9') return std::nullopt;
    value = value * 10 + static_cast<unsigned>(c - '0');
  }
  if (value > 65535) return std::nullopt;
  std::string address = host == "localhost" ? std::string("127.0.0.1") : std::string(host);
  beast::error_code ec;
  net::ip::make_address(address, ec);
  if (ec) return std::nullopt;
  return std::make_pair(std::move(address), static_cast<std::uint16_t>(value));
}

}  // namespace softarm::server
