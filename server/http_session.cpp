#include "server/http_session.hpp"

#include <boost/asio/dispatch.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/write.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket/rfc6455.hpp>

#include <chrono>
#include <exception>
#include <filesystem>

#include "server/foxglove_session.hpp"
#include "server/http_util.hpp"
#include "server/requests.hpp"
#include "server/version.hpp"
#include "server/ws_session.hpp"

namespace softarm::server {

namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;
using namespace std::chrono_literals;
using Reply = HttpSession::Reply;
using http_util::dump;

namespace {

constexpr std::string_view kTokenCookie = "softarm_token";
constexpr std::size_t kHeaderLimit = 16 * 1024;
constexpr std::size_t kExportChunkBytes = 64 * 1024;  // gathered before one chunk is written
constexpr std::size_t kDrainBytes = 1024 * 1024;      // read and dropped after a refused body
constexpr auto kDrainTimeout = 1s;

// The dashboard loads its own scripts, styles and uPlot (web/node_modules), talks to its own API
// and /ws, and shows PNG figures as blob: URLs; nothing inline, nothing from elsewhere, and no
// page may frame it.
constexpr const char* kDashboardCsp =
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob: data:; "
    "connect-src 'self'; font-src 'self'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'";
// JSON, CSV and PNG answers are data, never a document.
constexpr const char* kDataCsp = "default-src 'none'; frame-ancestors 'none'";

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

Reply unauthorized() {
  Reply reply = error_reply(
      401, "unauthorized",
      "a valid token is needed (Authorization: Bearer, cookie " + std::string(kTokenCookie) + ", or ?token= on /ws)");
  reply.headers.emplace_back("WWW-Authenticate", "Bearer realm=\"softarm\"");
  return reply;
}

Reply forbidden_origin() { return error_reply(403, "forbidden_origin", "requests from another origin are refused"); }

// Sec-WebSocket-Protocol lists the subprotocols a client offers, comma separated.
bool offers_subprotocol(const HttpRequest& req, std::string_view wanted) {
  const auto offers = req.equal_range(http::field::sec_websocket_protocol);
  for (auto header = offers.first; header != offers.second; ++header) {
    std::string_view list = header->value();
    while (!list.empty()) {
      const std::size_t comma = list.find(',');
      if (http_util::trim(list.substr(0, comma)) == wanted) return true;
      list = comma == std::string_view::npos ? std::string_view{} : list.substr(comma + 1);
    }
  }
  return false;
}

bool changes_state(http::verb method) {
  return method == http::verb::post || method == http::verb::put || method == http::verb::delete_ ||
         method == http::verb::patch;
}

template <class Response>
void set_common_headers(Response& res, std::string_view content_type, bool document) {
  res.set(http::field::server, kServerName);
  res.set(http::field::content_type, content_type);
  res.set("X-Content-Type-Options", "nosniff");
  res.set("X-Frame-Options", "DENY");
  res.set("Content-Security-Policy", document ? kDashboardCsp : kDataCsp);
}

}  // namespace

HttpSession::HttpSession(Hub& hub, tcp::socket&& socket) : hub_(hub), stream_(std::move(socket)) {}

void HttpSession::run(ConnectionSlot slot) {
  slot_ = std::move(slot);
  net::dispatch(stream_.get_executor(), beast::bind_front_handler(&HttpSession::do_read, shared_from_this()));
}

void HttpSession::evict() {
  net::post(stream_.get_executor(), [self = shared_from_this()] {
    if (self->closed_) return;
    self->closed_ = true;
    beast::error_code ignored;
    self->stream_.socket().shutdown(tcp::socket::shutdown_both, ignored);
    self->stream_.close();
  });
}

void HttpSession::do_read() {
  if (closed_) return;
  parser_.emplace();
  parser_->header_limit(kHeaderLimit);
  parser_->body_limit(hub_.options().body_limit);
  // The whole head within http_head_timeout of the connect (or of the last answer): a socket
  // that sends nothing, or a head byte by byte, does not keep its slot.
  stream_.expires_after(hub_.options().http_head_timeout);
  http::async_read_header(stream_, buffer_, *parser_,
                          beast::bind_front_handler(&HttpSession::on_header, shared_from_this()));
}

void HttpSession::on_header(beast::error_code ec, std::size_t) {
  if (closed_) return;
  if (ec == http::error::end_of_stream) return do_close();
  if (ec == beast::error::timeout) {
    hub_.count_head_timeout();
    closed_ = true;
    return stream_.close();
  }
  version_ = 11;
  keep_alive_ = false;
  head_ = false;
  if (ec && ec != http::error::body_limit) {
    if (ec == http::error::header_limit) {
      Reply reply = error_reply(431, "header_too_large", "request header fields too large");
      reply.close = true;
      return send(std::move(reply));
    }
    if (ec.category() == beast::http::make_error_code(http::error::bad_target).category() &&
        ec != http::error::partial_message) {
      Reply reply = error_reply(400, "bad_request", "malformed HTTP request: " + ec.message());
      reply.close = true;
      return send(std::move(reply));
    }
    return hub_.fail(ec, "http read");
  }
  if (!hub_.request_head_received(slot_.id())) {  // evicted meanwhile
    closed_ = true;
    return stream_.close();
  }
  if (ec == http::error::body_limit) return on_read(ec, 0);  // a Content-Length beyond the limit
  if (parser_->is_done()) return on_read({}, 0);
  // A body but no token: answered from its head alone (401 for the API, 405 for a file) without
  // waiting for the body, so nobody without the token can hold a slot by sending one slowly.
  if (!hub_.authorized(parser_->get(), nullptr)) {
    hub_.count_request();
    HttpRequest req = parser_->release();
    req.keep_alive(false);
    return handle(std::move(req));
  }
  stream_.expires_after(hub_.options().http_timeout);
  http::async_read(stream_, buffer_, *parser_, beast::bind_front_handler(&HttpSession::on_read, shared_from_this()));
}

void HttpSession::on_read(beast::error_code ec, std::size_t) {
  if (closed_) return;
  if (ec == http::error::body_limit) {
    hub_.count_request();
    if (parser_->is_header_done()) version_ = parser_->get().version();
    Reply reply = error_reply(413, "body_too_large",
                              "the body is larger than " + std::to_string(hub_.options().body_limit) + " bytes");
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
    return hub_.fail(ec, "http read");
  }
  hub_.count_request();
  handle(parser_->release());
}

void HttpSession::handle(HttpRequest req) {
  version_ = req.version();
  keep_alive_ = req.keep_alive();
  head_ = req.method() == http::verb::head;
  if (!hub_.host_allowed(req))
    return send(error_reply(421, "unknown_host",
                            "the Host header does not name this server (allowed: its listen address, loopback "
                            "names when it listens on loopback, and the configured hosts)"));
  const auto [path, query] = http_util::split_target(req.target());
  if (path.empty() || path.front() != '/')
    return send(error_reply(400, "bad_request", "the request target must be an absolute path"));
  if (path == "/ws" || path == "/foxglove") return handle_ws(std::move(req), path, query);
  if (path == "/metrics" || path == "/api" || path.starts_with("/api/")) return handle_api(std::move(req), path, query);
  return handle_static(req, path, query);
}

Reply HttpSession::method_not_allowed(const HttpRequest& req, const std::string& path, const std::string& allow) {
  Reply reply = error_reply(
      405, "method_not_allowed",
      "method " + std::string(req.method_string()) + " is not allowed on " + path + " (allowed: " + allow + ")");
  reply.headers.emplace_back("Allow", allow);
  return reply;
}

// /ws (WsSession) and /foxglove (FoxgloveSession, with its subprotocol): the same token, Origin
// rule and client limit.
void HttpSession::handle_ws(HttpRequest req, const std::string& path, const std::string& query) {
  const auto query_map = http_util::parse_query(query);
  if (!hub_.authorized(req, &query_map)) return send(unauthorized());
  if (!websocket::is_upgrade(req)) {
    if (req.method() != http::verb::get) return send(method_not_allowed(req, path, "GET"));
    Reply reply = error_reply(426, "upgrade_required", path + " speaks WebSocket");
    reply.headers.emplace_back("Upgrade", "websocket");
    return send(std::move(reply));
  }
  if (!hub_.origin_allowed(req)) return send(forbidden_origin());
  const bool foxglove = path == "/foxglove";
  if (foxglove && !offers_subprotocol(req, kFoxgloveSubprotocol))
    return send(error_reply(400, "bad_request",
                            "/foxglove speaks the WebSocket subprotocol " + std::string(kFoxgloveSubprotocol) +
                                ": ask for it in Sec-WebSocket-Protocol"));
  if (!hub_.try_open_ws()) return send(error_reply(503, "too_many_clients", "too many WebSocket clients"));
  closed_ = true;  // the socket is the WebSocket's now
  if (foxglove) {
    const auto lease = query_map.find("lease");
    std::make_shared<FoxgloveSession>(hub_, stream_.release_socket(), std::move(slot_),
                                      lease != query_map.end() ? lease->second : std::string())
        ->run(req);
    return;
  }
  std::make_shared<WsSession>(hub_, stream_.release_socket(), std::move(slot_))->run(req);
}

void HttpSession::handle_api(HttpRequest req, const std::string& path, const std::string& query) {
  const std::optional<RouteMatch> match = match_route(path);
  if (!(match && match->spec->access == Access::kPublic) && !hub_.authorized(req, nullptr)) return send(unauthorized());
  if (!match) return send(error_reply(404, "not_found", "no route " + std::string(req.method_string()) + " " + path));
  const RouteSpec& spec = *match->spec;
  if (!has(spec.methods, req.method())) return send(method_not_allowed(req, path, allow_header(spec.methods)));
  if (changes_state(req.method()) && !hub_.origin_allowed(req)) return send(forbidden_origin());

  // The e-stop lane: the Api call at once, here, with no lease check.
  if (spec.lane == Lane::kNetwork) {
    try {
      return send(result_reply(hub_.api().post_estop()));
    } catch (const std::exception& e) {
      hub_.log(std::string("api: ") + e.what());
      return send(error_reply(500, "internal_error", e.what()));
    }
  }

  if (has(spec.control, req.method())) {
    const auto key = req.find("X-Softarm-Lease");
    const std::string_view lease_key =
        key == req.end() ? std::string_view() : std::string_view(key->value().data(), key->value().size());
    if (const auto holder = hub_.lease_blocker(std::nullopt, lease_key))
      return send(result_reply(lease_held_error(*holder)));
  }

  Json body;
  if (has(spec.body, req.method())) {
    if (!http_util::is_json_content_type(req[http::field::content_type]))
      return send(error_reply(415, "unsupported_media_type", "the body must be application/json"));
    Parsed<Json> json = parse_json(req.body());
    if (!json) return send(result_reply(json.error()));
    body = std::move(json.value());
  }

  Hub* hub = &hub_;
  const std::int64_t id = match->id;
  switch (spec.route) {
    case Route::kHealth: return run_job([hub] { return json_reply(200, hub->api().health()); });
    case Route::kMetrics:
      return run_job([hub] {
        Reply reply;
        reply.content_type = "text/plain; version=0.0.4; charset=utf-8";
        reply.body = hub->api().metrics_text();
        if (!reply.body.empty() && reply.body.back() != '\n') reply.body += '\n';
        reply.body += hub->metrics_text();
        return reply;
      });
    case Route::kState: return run_job([hub] { return json_reply(200, hub->api().state()); });
    case Route::kConfig: return run_job([hub] { return json_reply(200, hub->api().config()); });
    case Route::kStability: {
      // ?kp=..&km=..: the report for proposed gains (a dry run of PUT /api/gains).
      Parsed<GainsRequest> proposed = parse_stability_query(http_util::parse_query(query));
      if (!proposed) return send(result_reply(proposed.error()));
      if (proposed.value().gains.empty()) return run_job([hub] { return json_reply(200, hub->api().stability()); });
      return run_job([hub, r = proposed.value()] { return result_reply(hub->api().stability_of(r)); });
    }
    case Route::kWorkspace: return run_job([hub] { return json_reply(200, hub->api().workspace()); });
    case Route::kGains: {
      auto request = parse_gains_request(body);
      if (!request) return send(result_reply(request.error()));
      return run_job([hub, r = request.value()] { return result_reply(hub->api().put_gains(r)); });
    }
    case Route::kEstimator: {
      auto request = parse_estimator_request(body);
      if (!request) return send(result_reply(request.error()));
      return run_job([hub, r = request.value()] { return result_reply(hub->api().put_estimator(r)); });
    }
    case Route::kTarget: {
      auto request = parse_target_request(body);
      if (!request) return send(result_reply(request.error()));
      return run_job([hub, r = request.value()] { return result_reply(hub->api().post_target(r)); });
    }
    case Route::kTrials: {
      if (req.method() == http::verb::get) {
        Parsed<TrialPage> page = parse_trial_page(http_util::parse_query(query));
        if (!page) return send(result_reply(page.error()));
        return run_job([hub, p = page.value()] { return result_reply(hub->api().list_trials(p)); });
      }
      auto request = parse_trial_request(body);
      if (!request) return send(result_reply(request.error()));
      return run_job([hub, r = request.value()] { return result_reply(hub->api().post_trial(r)); });
    }
    case Route::kTrial:
      if (req.method() == http::verb::delete_)
        return run_job([hub, id] { return result_reply(hub->api().delete_trial(id)); });
      return run_job([hub, id] { return result_reply(hub->api().get_trial(id)); });
    case Route::kTrialStop: return run_job([hub, id] { return result_reply(hub->api().stop_trial(id)); });
    case Route::kSamplesCsv: return start_export(id, "csv");
    case Route::kSamplesJson: return start_export(id, "json");
    case Route::kTrialMcap: return start_export(id, "mcap");
    case Route::kPlot:
      return run_job([hub, id, q = http_util::parse_query(query)] {
        std::string png;
        const ApiResult result = hub->api().plot_png(id, q, png);
        if (result.status >= 400) return result_reply(result);
        Reply reply;
        reply.content_type = "image/png";
        reply.body = std::move(png);
        reply.headers.emplace_back("Cache-Control", "no-store");
        return reply;
      });
    case Route::kDisturbance: {
      auto request = parse_disturbance_request(body);
      if (!request) return send(result_reply(request.error()));
      return run_job([hub, r = request.value()] { return result_reply(hub->api().post_disturbance(r)); });
    }
    case Route::kEstopReset: return run_job([hub] { return result_reply(hub->api().post_estop_reset()); });
    case Route::kTune: {
      if (req.method() == http::verb::get) return run_job([hub] { return result_reply(hub->api().get_tune()); });
      if (req.method() == http::verb::delete_) return run_job([hub] { return result_reply(hub->api().delete_tune()); });
      auto request = parse_tune_request(body);
      if (!request) return send(result_reply(request.error()));
      return run_job([hub, r = request.value()] { return result_reply(hub->api().post_tune(r)); });
    }
    case Route::kEstop: break;  // the network lane, above
  }
  send(error_reply(404, "not_found", "no route " + path));
}

void HttpSession::handle_static(const HttpRequest& req, const std::string& path, const std::string& query) {
  if (req.method() != http::verb::get && req.method() != http::verb::head)
    return send(method_not_allowed(req, path, "GET, HEAD"));
  const std::optional<std::string> relative = http_util::safe_relative_path(path);
  if (!relative) return send(error_reply(400, "bad_request", "refused path"));

  std::vector<std::pair<std::string, std::string>> headers;
  // A wrong token still gets the page (401, no cookie): it tells the user how to get a URL
  // with the right one, where a JSON error would leave them at a dead end.
  http::status status = http::status::ok;
  if (path == "/" && !query.empty()) {
    const auto query_map = http_util::parse_query(query);
    const auto token = query_map.find("token");
    if (token != query_map.end()) {
      if (!hub_.token_matches(token->second)) {
        status = http::status::unauthorized;
      } else {
        headers.emplace_back("Set-Cookie",
                             std::string(kTokenCookie) + "=" + token->second + "; Path=/; HttpOnly; SameSite=Strict");
      }
      headers.emplace_back("Cache-Control", "no-store");
    }
  }
  // Keeps a token in the address bar out of Referer headers.
  headers.emplace_back("Referrer-Policy", "no-referrer");

  const std::filesystem::path& root = hub_.options().web_root;
  if (root.empty()) return send(error_reply(404, "not_found", "no such file"));
  const std::optional<std::filesystem::path> file = http_util::resolve_in_root(root, *relative);
  if (!file) return send(error_reply(404, "not_found", "no such file"));

  beast::error_code ec;
  http::file_body::value_type body;
  body.open(file->c_str(), beast::file_mode::scan, ec);
  if (ec) return send(error_reply(404, "not_found", "no such file"));
  const std::uint64_t size = body.size();
  const std::string_view type = http_util::mime_type(file->native());

  auto decorate = [&](auto& res) {
    set_common_headers(res, type, true);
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

void HttpSession::run_job(std::function<Reply()> job) {
  hub_.run_work([self = shared_from_this(), job = std::move(job)] {
    Reply reply;
    try {
      reply = job();
    } catch (const std::exception& e) {
      self->hub_.log(std::string("api: ") + e.what());
      reply = error_reply(500, "internal_error", e.what());
    }
    net::post(self->stream_.get_executor(),
              [self, reply = std::move(reply)]() mutable { self->send(std::move(reply)); });
  });
}

void HttpSession::send(Reply reply) {
  if (closed_) return;
  auto decorate = [&](auto& res) {
    set_common_headers(res, reply.content_type, false);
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
void HttpSession::write(std::shared_ptr<Message> message) {
  const bool close = message->need_eof();
  stream_.expires_after(hub_.options().http_timeout);
  http::async_write(stream_, *message, [self = shared_from_this(), message, close](beast::error_code ec, std::size_t) {
    self->on_write(close, ec);
  });
}

void HttpSession::on_write(bool close, beast::error_code ec) {
  if (ec) return hub_.fail(ec, "http write");
  if (close) return do_close();
  hub_.awaiting_request(slot_.id());
  do_read();
}

// Sends FIN, then reads and drops what the client still sends (e.g. the rest of a refused
// body, bounded in bytes and time) so the kernel does not answer it with a reset that would
// destroy our response before the client read it.
void HttpSession::do_close() {
  beast::error_code ec;
  stream_.socket().shutdown(tcp::socket::shutdown_send, ec);
  if (ec) return;
  drain_left_ = kDrainBytes;
  stream_.expires_after(kDrainTimeout);
  do_drain();
}

void HttpSession::do_drain() {
  stream_.async_read_some(net::buffer(drain_buffer_), [self = shared_from_this()](beast::error_code ec, std::size_t n) {
    if (ec || n >= self->drain_left_) return self->stream_.close();
    self->drain_left_ -= n;
    self->do_drain();
  });
}

void HttpSession::start_export(std::int64_t id, const char* format) {
  if (!hub_.try_begin_download()) return send(error_reply(503, "busy", "too many downloads at once; try again"));
  const std::string_view kind(format);
  chunked_ = version_ >= 11;
  export_response_.emplace(http::status::ok, version_);
  auto& res = *export_response_;
  set_common_headers(res,
                     kind == "csv"    ? "text/csv; charset=utf-8"
                     : kind == "mcap" ? "application/octet-stream"
                                      : "application/json",
                     false);
  res.set(http::field::content_disposition, "attachment; filename=\"trial-" + std::to_string(id) + "." + format + "\"");
  res.set(http::field::cache_control, "no-store");
  res.keep_alive(chunked_ && keep_alive_);
  if (chunked_) res.chunked(true);
  export_serializer_.emplace(res);
  hub_.run_export([self = shared_from_this(), id, format = std::string(format)] { self->export_samples(id, format); });
}

// On an export thread. Api::export_samples pushes text; it is gathered into chunks of about
// kExportChunkBytes, one on the wire while the next fills (at most two in memory).
void HttpSession::export_samples(std::int64_t id, const std::string& format) {
  struct Slot {
    Hub& hub;
    ~Slot() { hub.end_download(); }
  } slot{hub_};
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
    result = hub_.api().export_samples(id, format, [&](std::string_view chunk) {
      if (failed || hub_.stopping()) return false;
      if (pending.empty()) pending.reserve(kExportChunkBytes + chunk.size());
      pending.append(chunk);
      return pending.size() < kExportChunkBytes || flush(false);
    });
  } catch (const std::exception& e) {
    hub_.log(std::string("export: ") + e.what());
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

beast::error_code HttpSession::wait(std::future<beast::error_code>& future) {
  while (future.wait_for(50ms) != std::future_status::ready)
    if (hub_.stopping()) return net::error::operation_aborted;
  try {
    return future.get();
  } catch (const std::future_error&) {
    return net::error::operation_aborted;
  }
}

std::future<beast::error_code> HttpSession::post_stream_part(StreamPart part) {
  part.done = std::make_shared<std::promise<beast::error_code>>();
  auto future = part.done->get_future();
  net::post(stream_.get_executor(), [self = shared_from_this(), part = std::move(part)]() mutable {
    self->write_stream_part(std::move(part));
  });
  return future;
}

void HttpSession::write_stream_part(StreamPart part) {
  auto self = shared_from_this();
  stream_.expires_after(hub_.options().http_timeout);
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
    auto handler = [inner = next(std::move(part)), data](beast::error_code ec, std::size_t n) mutable { inner(ec, n); };
    if (chunked_) return net::async_write(stream_, http::make_chunk(buffer), std::move(handler));
    return net::async_write(stream_, buffer, std::move(handler));
  }
  if (part.last && chunked_) {
    part.last = false;
    return net::async_write(stream_, http::make_chunk_last(), next(std::move(part)));
  }
  part.done->set_value({});
}

void HttpSession::on_export_done(bool ok) {
  export_serializer_.reset();
  export_response_.reset();
  if (!ok) return stream_.close();
  if (chunked_ && keep_alive_) {
    hub_.awaiting_request(slot_.id());
    return do_read();
  }
  do_close();
}

}  // namespace softarm::server
