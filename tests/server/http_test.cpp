// The HTTP / WebSocket front end against an in-test Api that records its calls. Every socket is
// on 127.0.0.1 with an ephemeral port.
#include "server/http_server.hpp"
#include "tests/server/ws_client.hpp"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <boost/asio/connect.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>

#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <filesystem>
#include <fstream>
#include <future>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

namespace softarm::server {
namespace {

namespace beast = boost::beast;
namespace http = beast::http;
namespace net = boost::asio;
using tcp = net::ip::tcp;
using namespace std::chrono_literals;
using ::testing::HasSubstr;
using ::testing::Not;

constexpr const char* kToken = "test-token_42";
using Headers = testing::Headers;

// ---------------------------------------------------------------------------------------------
// Holds the Api calls that pass it while closed, as slow work would.
class Gate {
 public:
  void close() {
    std::lock_guard lock(mutex_);
    open_ = false;
  }
  void open() {
    std::lock_guard lock(mutex_);
    open_ = true;
    cv_.notify_all();
  }
  void pass() {
    std::unique_lock lock(mutex_);
    ++waiting_;
    cv_.notify_all();
    cv_.wait(lock, [&] { return open_; });
    --waiting_;
  }
  // Until n calls wait here.
  bool wait_for_waiting(int n, std::chrono::milliseconds timeout) {
    std::unique_lock lock(mutex_);
    return cv_.wait_for(lock, timeout, [&] { return waiting_ >= n; });
  }

 private:
  std::mutex mutex_;
  std::condition_variable cv_;
  bool open_ = true;
  int waiting_ = 0;
};

// An Api that answers at once (unless a gate holds it) and remembers what it was asked.
class FakeApi : public Api {
 public:
  std::size_t state_padding = 32;  // bytes of filler in each state (set before start)
  int export_rows = 50000;

  Json health() override {
    record("health");
    return Json{{"status", "ok"}, {"version", "test"}, {"preset", "paper-sim"}, {"plant", "sim"}};
  }
  Json state() override {
    state_calls.fetch_add(1);
    Json state = Json::object();
    state["type"] = "state";
    state["seq"] = seq.fetch_add(1);
    state["mode"] = "idle";
    state["pad"] = std::string(state_padding, 'p');
    return state;
  }
  Json config() override { return Json{{"preset", "paper-sim"}, {"rates", {{"state_hz", 50}}}}; }
  Json stability() override { return Json{{"ok", true}}; }
  ApiResult stability_of(const GainsRequest& proposed) override {
    record("stability_of kp=" + std::to_string(proposed.gains.count("kp") ? proposed.gains.at("kp") : -1.0));
    return ApiResult{200, Json{{"ok", false}}};
  }
  Json workspace() override { return Json{{"fmas", 1}, {"points_m", Json::array({Json::array({0.0, 0.02, 0.0})})}}; }
  ApiResult put_gains(const GainsRequest& request) override {
    record("put_gains");
    std::lock_guard lock(mutex);
    last_gains = request;
    return ok();
  }
  ApiResult put_estimator(const EstimatorRequest& request) override {
    record(std::string("put_estimator ") + control::to_string(request.estimator));
    return ok();
  }
  ApiResult post_target(const TargetRequest& request) override {
    target_gate.pass();
    record("post_target " + std::to_string(request.target_m.x()));
    return ok();
  }
  ApiResult post_trial(const TrialRequest& request) override {
    record("post_trial " + request.name);
    ApiResult result;
    result.status = 201;
    result.body["id"] = 1;
    return result;
  }
  ApiResult stop_trial(std::int64_t id) override { return recorded("stop_trial " + std::to_string(id)); }
  ApiResult list_trials(const TrialPage& page) override {
    record("list_trials");
    record("list_trials limit=" + std::to_string(page.limit) +
           " before=" + (page.before ? std::to_string(*page.before) : std::string("none")));
    ApiResult result;
    result.body["trials"] = Json::array();
    return result;
  }
  ApiResult get_trial(std::int64_t id) override { return recorded("get_trial " + std::to_string(id)); }
  ApiResult delete_trial(std::int64_t id) override { return recorded("delete_trial " + std::to_string(id)); }
  ApiResult post_disturbance(const DisturbanceRequest& request) override {
    return recorded("post_disturbance " + std::to_string(request.duration_s));
  }
  ApiResult post_estop() override { return recorded("post_estop"); }
  ApiResult post_estop_reset() override { return recorded("post_estop_reset"); }
  std::string metrics_text() override {
    return "# TYPE softarm_loop_overruns_total counter\nsoftarm_loop_overruns_total 0\n";
  }

  // Trial 1 has export_rows rows, handed over one sink call per row.
  ApiResult export_samples(std::int64_t id, std::string_view format,
                           const std::function<bool(std::string_view)>& sink) override {
    record("export_samples " + std::to_string(id) + " " + std::string(format));
    if (id != 1) return api_error(404, "not_found", "no trial " + std::to_string(id));
    if (format == "csv") {
      if (!sink("seq,t_s,tip_x_m\n")) return ok();
      for (int i = 0; i < export_rows; ++i)
        if (!sink(csv_row(i))) return ok();
    } else {
      if (!sink("[")) return ok();
      for (int i = 0; i < export_rows; ++i)
        if (!sink((i ? "," : "") + json_row(i))) return ok();
      sink("]");
    }
    return ok();
  }
  ApiResult plot_png(std::int64_t id, const std::map<std::string, std::string>& query, std::string& png) override {
    plot_gate.pass();
    record("plot_png " + std::to_string(id));
    std::lock_guard lock(mutex);
    last_query = query;
    png = std::string("\x89PNG\r\n\x1a\n", 8) + "fake";
    return ok();
  }
  void on_event(std::function<void(const Json& event)> callback) override {
    std::lock_guard lock(mutex);
    listeners.push_back(std::move(callback));
  }

  void emit(const Json& event) {
    std::vector<std::function<void(const Json&)>> copy;
    {
      std::lock_guard lock(mutex);
      copy = listeners;
    }
    for (const auto& listener : copy) listener(event);
  }
  bool called(const std::string& call) {
    std::lock_guard lock(mutex);
    return std::find(calls.begin(), calls.end(), call) != calls.end();
  }
  std::size_t count(const std::string& call) {
    std::lock_guard lock(mutex);
    return static_cast<std::size_t>(std::count(calls.begin(), calls.end(), call));
  }

  static std::string csv_row(int i) { return std::to_string(i) + "," + std::to_string(i * 0.001) + ",0.25\n"; }
  static std::string json_row(int i) { return "{\"seq\":" + std::to_string(i) + "}"; }
  std::string expected_csv() const {
    std::string out = "seq,t_s,tip_x_m\n";
    for (int i = 0; i < export_rows; ++i) out += csv_row(i);
    return out;
  }

  std::mutex mutex;
  std::vector<std::string> calls;
  std::optional<GainsRequest> last_gains;
  std::map<std::string, std::string> last_query;
  std::vector<std::function<void(const Json&)>> listeners;
  std::atomic<int> state_calls{0};
  std::atomic<std::int64_t> seq{0};
  Gate plot_gate;    // holds plot_png (a long render)
  Gate target_gate;  // holds post_target (App's locks held elsewhere)

 private:
  static ApiResult ok() {
    ApiResult result;
    result.body["ok"] = true;
    return result;
  }
  void record(std::string call) {
    std::lock_guard lock(mutex);
    calls.push_back(std::move(call));
  }
  ApiResult recorded(std::string call) {
    record(std::move(call));
    return ok();
  }
};

// ---------------------------------------------------------------------------------------------
// Clients

struct Response {
  unsigned status = 0;
  http::fields headers;
  std::string body;
  bool chunked = false;
  Json json() const { return Json::parse(body); }
  std::string header(http::field field) const { return std::string(headers[field]); }
  std::string header(std::string_view name) const { return std::string(headers[name]); }
  std::string error_code() const { return json()["error"]["code"].get<std::string>(); }
};

Response http_request(std::uint16_t port, http::verb method, const std::string& target, const Headers& headers = {},
                      const std::string& body = "", const std::string& content_type = "application/json") {
  net::io_context ioc;
  tcp::socket socket(ioc);
  socket.connect({net::ip::make_address("127.0.0.1"), port});
  http::request<http::string_body> req{method, target, 11};
  req.set(http::field::host, "127.0.0.1:" + std::to_string(port));
  for (const auto& [name, value] : headers) req.set(name, value);
  if (!body.empty()) {
    req.set(http::field::content_type, content_type);
    req.body() = body;
  }
  req.prepare_payload();
  http::write(socket, req);
  beast::flat_buffer buffer;
  http::response_parser<http::string_body> parser;
  parser.body_limit(std::numeric_limits<std::uint64_t>::max());
  parser.skip(method == http::verb::head);
  http::read(socket, buffer, parser);
  Response out;
  out.status = parser.get().result_int();
  out.chunked = parser.get().chunked();
  for (const auto& field : parser.get()) out.headers.insert(field.name_string(), field.value());
  out.body = parser.get().body();
  beast::error_code ignored;
  socket.shutdown(tcp::socket::shutdown_both, ignored);
  return out;
}

Headers bearer(const std::string& token = kToken) { return {{"Authorization", "Bearer " + token}}; }

using testing::WsClient;

template <class Predicate>
bool eventually(Predicate predicate, std::chrono::milliseconds timeout = 5000ms) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < deadline) {
    if (predicate()) return true;
    std::this_thread::sleep_for(10ms);
  }
  return predicate();
}

// ---------------------------------------------------------------------------------------------

class HttpServerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = std::filesystem::temp_directory_path() / ("softarm_http_test_" + std::to_string(::getpid()) + "_" +
                                                     ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::remove_all(dir_);
    std::filesystem::create_directories(dir_ / "web" / "sub");
    write(dir_ / "web" / "index.html", "<html>softarm dashboard</html>");
    write(dir_ / "web" / "app.js", "console.log('hi');");
    write(dir_ / "web" / "sub" / "index.html", "<html>sub</html>");
    write(dir_ / "secret.txt", "TOP-SECRET-OUTSIDE-WEB-ROOT");
  }

  void TearDown() override {
    server_.reset();
    std::filesystem::remove_all(dir_);
  }

  HttpServerOptions options() const {
    HttpServerOptions o;
    o.port = 0;
    o.token = kToken;
    o.web_root = dir_ / "web";
    o.log = [](std::string_view) {};
    return o;
  }

  void start(HttpServerOptions o) {
    server_ = std::make_unique<HttpServer>(api_, std::move(o));
    port_ = server_->start().port();
  }
  void start() { start(options()); }

  static void write(const std::filesystem::path& path, const std::string& text) { std::ofstream(path) << text; }

  Response get(const std::string& target, const Headers& headers = bearer()) {
    return http_request(port_, http::verb::get, target, headers);
  }
  Response post(const std::string& target, const std::string& body, const Headers& headers = bearer()) {
    return http_request(port_, http::verb::post, target, headers, body);
  }
  std::string origin() const { return "http://127.0.0.1:" + std::to_string(port_); }

  FakeApi api_;
  std::unique_ptr<HttpServer> server_;
  std::uint16_t port_ = 0;
  std::filesystem::path dir_;
};

TEST_F(HttpServerTest, HealthNeedsNoToken) {
  start();
  const Response res = get("/api/health", {});
  EXPECT_EQ(res.status, 200u);
  EXPECT_EQ(res.json()["status"], "ok");
  EXPECT_THAT(res.header(http::field::content_type), HasSubstr("application/json"));
  EXPECT_TRUE(api_.called("health"));
  EXPECT_EQ(http_request(port_, http::verb::post, "/api/health").status, 405u);
}

TEST_F(HttpServerTest, EverythingElseNeedsTheToken) {
  start();
  for (const std::string target :
       {"/api/state", "/api/config", "/api/workspace", "/api/trials", "/api/nothing-here", "/metrics"}) {
    const Response none = get(target, {});
    EXPECT_EQ(none.status, 401u) << target;
    EXPECT_EQ(none.error_code(), "unauthorized") << target;
    EXPECT_THAT(none.header(http::field::www_authenticate), HasSubstr("Bearer"));
    EXPECT_EQ(get(target, bearer("wrong-token")).status, 401u) << target;
    EXPECT_EQ(get(target, {{"Cookie", "softarm_token=wrong"}}).status, 401u) << target;
  }
  EXPECT_EQ(get("/api/state").status, 200u);
  EXPECT_EQ(get("/api/state", {{"Cookie", std::string("theme=dark; softarm_token=") + kToken}}).status, 200u);
  EXPECT_EQ(get("/api/state", {{"Authorization", std::string("bearer  ") + kToken}}).status, 200u);
  // ?token= is for /ws (and the dashboard's first load) only.
  EXPECT_EQ(get(std::string("/api/state?token=") + kToken, {}).status, 401u);
  // A wrong Bearer does not lock out a right cookie, and vice versa.
  EXPECT_EQ(
      get("/api/state", {{"Authorization", "Bearer nope"}, {"Cookie", std::string("softarm_token=") + kToken}}).status,
      200u);
  EXPECT_EQ(http_request(port_, http::verb::post, "/api/estop").status, 401u);
  EXPECT_FALSE(api_.called("post_estop"));
}

TEST_F(HttpServerTest, MetricsCombineApiAndTransport) {
  start();
  const Response res = get("/metrics");
  EXPECT_EQ(res.status, 200u);
  EXPECT_THAT(res.header(http::field::content_type), HasSubstr("text/plain"));
  EXPECT_THAT(res.body, HasSubstr("softarm_loop_overruns_total 0\n"));
  EXPECT_THAT(res.body, HasSubstr("softarm_ws_clients 0\n"));
  EXPECT_THAT(res.body, HasSubstr("softarm_ws_dropped_frames_total"));
}

TEST_F(HttpServerTest, DashboardTokenSetsCookie) {
  start();
  const Response first = get(std::string("/?token=") + kToken, {});
  EXPECT_EQ(first.status, 200u);
  EXPECT_EQ(first.body, "<html>softarm dashboard</html>");
  const std::string cookie = first.header(http::field::set_cookie);
  EXPECT_THAT(cookie, HasSubstr(std::string("softarm_token=") + kToken));
  EXPECT_THAT(cookie, HasSubstr("HttpOnly"));
  EXPECT_THAT(cookie, HasSubstr("SameSite=Strict"));
  EXPECT_EQ(first.header("Referrer-Policy"), "no-referrer");

  const Response guessed = get("/?token=guess", {});
  EXPECT_EQ(guessed.status, 401u);
  EXPECT_EQ(guessed.body, "<html>softarm dashboard</html>");  // the page explains what to do
  EXPECT_TRUE(guessed.header(http::field::set_cookie).empty());
  const Response plain = get("/", {});
  EXPECT_EQ(plain.status, 200u);
  EXPECT_TRUE(plain.header(http::field::set_cookie).empty());

  const Response js = get("/app.js", {});
  EXPECT_EQ(js.status, 200u);
  EXPECT_THAT(js.header(http::field::content_type), HasSubstr("text/javascript"));
  EXPECT_EQ(get("/sub/", {}).body, "<html>sub</html>");
  EXPECT_EQ(get("/sub", {}).body, "<html>sub</html>");
  EXPECT_EQ(get("/missing.html", {}).status, 404u);
  const Response head = http_request(port_, http::verb::head, "/app.js");
  EXPECT_EQ(head.status, 200u);
  EXPECT_EQ(head.header(http::field::content_length), "18");
  EXPECT_TRUE(head.body.empty());
  EXPECT_EQ(http_request(port_, http::verb::post, "/app.js", {}, "{}").status, 405u);
}

TEST_F(HttpServerTest, UnknownRoutesAndMethods) {
  start();
  const Response unknown = get("/api/nope");
  EXPECT_EQ(unknown.status, 404u);
  EXPECT_EQ(unknown.error_code(), "not_found");
  EXPECT_EQ(get("/api/trials/abc").status, 404u);
  EXPECT_EQ(get("/api/trials/1/other").status, 404u);
  EXPECT_EQ(get("/api/state/").status, 404u);

  const Response wrong = http_request(port_, http::verb::delete_, "/api/state", bearer());
  EXPECT_EQ(wrong.status, 405u);
  EXPECT_EQ(wrong.error_code(), "method_not_allowed");
  EXPECT_EQ(wrong.header(http::field::allow), "GET");
  EXPECT_EQ(get("/api/target").header(http::field::allow), "POST");
  EXPECT_EQ(http_request(port_, http::verb::put, "/api/trials", bearer(), "{}").header(http::field::allow),
            "GET, POST");
  EXPECT_EQ(http_request(port_, http::verb::post, "/api/trials/3", bearer(), "{}").header(http::field::allow),
            "GET, DELETE");
}

TEST_F(HttpServerTest, BodiesAreChecked) {
  start();
  const Response malformed = post("/api/target", "{\"target_m\":[0,0,");
  EXPECT_EQ(malformed.status, 400u);
  EXPECT_EQ(malformed.error_code(), "bad_json");

  const Response unknown = post("/api/target", R"({"target_m":[0,0,0],"speed":1,"mode":"x"})");
  EXPECT_EQ(unknown.status, 400u);
  EXPECT_EQ(unknown.error_code(), "bad_request");
  EXPECT_THAT(unknown.json()["error"]["message"].get<std::string>(), HasSubstr("\"speed\""));
  EXPECT_THAT(unknown.json()["error"]["message"].get<std::string>(), HasSubstr("\"mode\""));

  const Response overflow = post("/api/target", R"({"target_m":[1e999,0,0]})");
  EXPECT_EQ(overflow.status, 422u);
  EXPECT_EQ(overflow.error_code(), "invalid_value");
  EXPECT_EQ(post("/api/target", R"({"target_m":["NaN",0,0]})").status, 400u);
  EXPECT_EQ(http_request(port_, http::verb::put, "/api/gains", bearer(), R"({"kp":-1})").status, 422u);

  const Response text =
      http_request(port_, http::verb::post, "/api/target", bearer(), R"({"target_m":[0,0,0]})", "text/plain");
  EXPECT_EQ(text.status, 415u);
  EXPECT_EQ(text.error_code(), "unsupported_media_type");

  const std::string huge = R"({"name":")" + std::string(300 * 1024, 'x') + R"(","estimator":"integral"})";
  const Response too_large = post("/api/trials", huge);
  EXPECT_EQ(too_large.status, 413u);
  EXPECT_EQ(too_large.error_code(), "body_too_large");

  EXPECT_EQ(api_.count("post_target 0.000000"), 0u);
  EXPECT_FALSE(api_.called("put_gains"));
  // The server is still fine.
  EXPECT_EQ(post("/api/target", R"({"target_m":[0.5,0,0]})", bearer()).status, 200u);
  EXPECT_TRUE(api_.called("post_target 0.500000"));
}

TEST_F(HttpServerTest, StaticPathsNeverLeaveTheWebRoot) {
  start();
  for (const std::string target :
       {"/../secret.txt", "/%2e%2e/secret.txt", "/%2e%2e%2fsecret.txt", "/..%2fsecret.txt", "/sub/../../secret.txt",
        "/sub/%2E%2E/%2E%2E/secret.txt", "//etc/passwd", "/%2fetc%2fpasswd", "/..\\secret.txt", "/%5c..%5csecret.txt",
        "/index.html%00.png", "/.hidden", "/%", "/%zz", "/sub/./index.html"}) {
    const Response res = get(target, {});
    EXPECT_TRUE(res.status == 400u || res.status == 404u) << target << " -> " << res.status;
    EXPECT_THAT(res.body, Not(HasSubstr("TOP-SECRET"))) << target;
    EXPECT_THAT(res.body, Not(HasSubstr("root:"))) << target;
  }
  // Double encoding decodes once: "%252e%252e" is the literal (missing) file "%2e%2e".
  EXPECT_EQ(get("/%252e%252e/secret.txt", {}).status, 404u);
}

TEST_F(HttpServerTest, RoutesReachTheApi) {
  start();
  const Response gains = http_request(port_, http::verb::put, "/api/gains", bearer(), R"({"kp":0.3,"force":true})");
  EXPECT_EQ(gains.status, 200u);
  {
    std::lock_guard lock(api_.mutex);
    ASSERT_TRUE(api_.last_gains.has_value());
    EXPECT_DOUBLE_EQ(api_.last_gains->gains.at("kp"), 0.3);
    EXPECT_TRUE(api_.last_gains->force);
  }
  EXPECT_EQ(http_request(port_, http::verb::put, "/api/estimator", bearer(), R"({"estimator":"rbfnn"})").status, 200u);
  EXPECT_TRUE(api_.called("put_estimator rbfnn"));
  const Response trial = post("/api/trials", R"({"name":"t1","estimator":"integral","duration_s":10})");
  EXPECT_EQ(trial.status, 201u);
  EXPECT_EQ(trial.json()["id"], 1);
  EXPECT_EQ(get("/api/trials").status, 200u);
  EXPECT_EQ(get("/api/trials/5").status, 200u);
  EXPECT_EQ(http_request(port_, http::verb::delete_, "/api/trials/6", bearer()).status, 200u);
  EXPECT_EQ(post("/api/trials/7/stop", "").status, 200u);
  EXPECT_EQ(post("/api/disturbance", R"({"force_n":[0.01,0,0],"duration_s":2})").status, 200u);
  EXPECT_EQ(post("/api/estop", "").status, 200u);
  EXPECT_EQ(post("/api/estop/reset", "").status, 200u);
  EXPECT_EQ(get("/api/stability").json()["ok"], true);
  EXPECT_EQ(get("/api/stability?kp=0.5").json()["ok"], false);
  EXPECT_TRUE(api_.called("stability_of kp=0.500000"));
  EXPECT_EQ(get("/api/stability?kp=abc").status, 422u);
  EXPECT_EQ(get("/api/stability?gain=1").status, 400u);
  EXPECT_EQ(get("/api/workspace").json()["points_m"].size(), 1u);
  EXPECT_EQ(get("/api/config").json()["preset"], "paper-sim");
  EXPECT_EQ(get("/api/state").json()["type"], "state");
  for (const char* call : {"post_trial t1", "list_trials", "get_trial 5", "delete_trial 6", "stop_trial 7",
                           "post_disturbance 2.000000", "post_estop", "post_estop_reset"})
    EXPECT_TRUE(api_.called(call)) << call;

  const Response png = get("/api/trials/9/plot.png?signals=tip_x_m%2Cu&width=640&height=480");
  EXPECT_EQ(png.status, 200u);
  EXPECT_EQ(png.header(http::field::content_type), "image/png");
  EXPECT_EQ(png.body.substr(1, 3), "PNG");
  std::lock_guard lock(api_.mutex);
  EXPECT_EQ(api_.last_query.at("signals"), "tip_x_m,u");
  EXPECT_EQ(api_.last_query.at("width"), "640");
  EXPECT_EQ(api_.last_query.at("height"), "480");
}

TEST_F(HttpServerTest, ForeignOriginCannotChangeState) {
  start();
  const Response foreign =
      post("/api/target", R"({"target_m":[0,0,0]})",
           {{"Authorization", std::string("Bearer ") + kToken}, {"Origin", "http://evil.example"}});
  EXPECT_EQ(foreign.status, 403u);
  EXPECT_EQ(foreign.error_code(), "forbidden_origin");
  EXPECT_EQ(post("/api/estop", "", {{"Authorization", std::string("Bearer ") + kToken}, {"Origin", "null"}}).status,
            403u);
  EXPECT_EQ(post("/api/estop", "", {{"Authorization", std::string("Bearer ") + kToken}, {"Origin", origin()}}).status,
            200u);
  const std::string localhost = "http://localhost:" + std::to_string(port_);
  EXPECT_EQ(post("/api/estop", "", {{"Authorization", std::string("Bearer ") + kToken}, {"Origin", localhost}}).status,
            200u);
  // Reads are not state-changing.
  EXPECT_EQ(
      get("/api/state", {{"Authorization", std::string("Bearer ") + kToken}, {"Origin", "http://evil.example"}}).status,
      200u);
}

TEST_F(HttpServerTest, SamplesStreamChunkedAndComplete) {
  start();
  const Response csv = get("/api/trials/1/samples.csv");
  EXPECT_EQ(csv.status, 200u);
  EXPECT_TRUE(csv.chunked);
  EXPECT_THAT(csv.header(http::field::content_type), HasSubstr("text/csv"));
  EXPECT_THAT(csv.header(http::field::content_disposition), HasSubstr("trial-1.csv"));
  EXPECT_GT(csv.body.size(), 1'000'000u);  // many chunks
  EXPECT_EQ(csv.body, api_.expected_csv());

  const Response json = get("/api/trials/1/samples.json");
  EXPECT_EQ(json.status, 200u);
  EXPECT_TRUE(json.chunked);
  const Json rows = json.json();
  ASSERT_TRUE(rows.is_array());
  EXPECT_EQ(rows.size(), static_cast<std::size_t>(api_.export_rows));
  EXPECT_EQ(rows.back()["seq"], api_.export_rows - 1);

  const Response missing = get("/api/trials/2/samples.csv");
  EXPECT_EQ(missing.status, 404u);
  EXPECT_FALSE(missing.chunked);
  EXPECT_EQ(missing.error_code(), "not_found");
}

TEST_F(HttpServerTest, KeepAliveServesSeveralRequestsOnOneConnection) {
  start();
  net::io_context ioc;
  tcp::socket socket(ioc);
  socket.connect({net::ip::make_address("127.0.0.1"), port_});
  beast::flat_buffer buffer;
  for (const char* target : {"/api/state", "/api/trials/1/samples.csv", "/api/config", "/api/trials/1/samples.json"}) {
    http::request<http::empty_body> req{http::verb::get, target, 11};
    req.set(http::field::authorization, std::string("Bearer ") + kToken);
    http::write(socket, req);
    http::response_parser<http::string_body> parser;
    parser.body_limit(std::numeric_limits<std::uint64_t>::max());
    http::read(socket, buffer, parser);
    EXPECT_EQ(parser.get().result_int(), 200u) << target;
    EXPECT_TRUE(parser.get().keep_alive()) << target;
  }
}

TEST_F(HttpServerTest, WebSocketTokenSources) {
  start();
  EXPECT_EQ(WsClient().connect(port_, std::string("/ws?token=") + kToken), 101u);
  EXPECT_EQ(WsClient().connect(port_, "/ws", bearer()), 101u);
  EXPECT_EQ(WsClient().connect(port_, "/ws", {{"Cookie", std::string("softarm_token=") + kToken}}), 101u);
  EXPECT_EQ(WsClient().connect(port_, "/ws"), 401u);
  EXPECT_EQ(WsClient().connect(port_, "/ws?token=wrong"), 401u);
  EXPECT_EQ(WsClient().connect(port_, std::string("/ws?token=") + kToken, {{"Origin", "http://evil.example"}}), 403u);
  EXPECT_EQ(WsClient().connect(port_, std::string("/ws?token=") + kToken, {{"Origin", "http://127.0.0.1:1"}}), 403u);
  EXPECT_EQ(WsClient().connect(port_, std::string("/ws?token=") + kToken, {{"Origin", origin()}}), 101u);
  EXPECT_EQ(get("/ws").status, 426u);
}

TEST_F(HttpServerTest, HelloThenStatesAtTheConfiguredRate) {
  start();
  WsClient a;
  WsClient b;
  ASSERT_EQ(a.connect(port_, std::string("/ws?token=") + kToken), 101u);
  ASSERT_EQ(b.connect(port_, std::string("/ws?token=") + kToken), 101u);
  const std::optional<Json> hello = a.read();
  ASSERT_TRUE(hello.has_value());
  EXPECT_EQ((*hello)["type"], "hello");
  EXPECT_EQ((*hello)["config"]["preset"], "paper-sim");
  EXPECT_EQ((*hello)["state"]["type"], "state");
  EXPECT_TRUE((*hello)["lease"]["holder"].is_null());
  ASSERT_EQ((*b.read())["type"], "hello");

  // Both clients read for 2 s; the Api's state is taken once per tick, not once per client.
  std::thread reader_b([&] {
    const auto end = std::chrono::steady_clock::now() + 2200ms;
    while (std::chrono::steady_clock::now() < end && b.read(1000ms)) {
    }
  });
  const int calls_before = api_.state_calls.load();
  std::vector<std::chrono::steady_clock::time_point> arrivals;
  std::int64_t last_seq = -1;
  const auto start_time = std::chrono::steady_clock::now();
  while (std::chrono::steady_clock::now() - start_time < 2000ms) {
    const std::optional<Json> message = a.read(1000ms);
    ASSERT_TRUE(message.has_value());
    ASSERT_EQ((*message)["type"], "state");
    const std::int64_t seq = (*message)["seq"].get<std::int64_t>();
    EXPECT_GT(seq, last_seq);
    last_seq = seq;
    arrivals.push_back(std::chrono::steady_clock::now());
  }
  const int calls = api_.state_calls.load() - calls_before;
  reader_b.join();
  ASSERT_GE(arrivals.size(), 10u);
  const double span_s = std::chrono::duration<double>(arrivals.back() - arrivals.front()).count();
  const double rate_hz = static_cast<double>(arrivals.size() - 1) / span_s;
  // Absolute deadlines: never above the 50 Hz asked for; below it only by what a loaded machine
  // costs (36 Hz seen at a load of 8).
  EXPECT_LE(rate_hz, 52.5);
  EXPECT_GE(rate_hz, 25.0);
  // One state read per tick, shared by both clients: each client gets every one (not ~2x).
  EXPECT_NEAR(calls, static_cast<int>(arrivals.size()), 3);
}

TEST_F(HttpServerTest, MessagesAreAnsweredWithTheirId) {
  start();
  WsClient a;
  ASSERT_EQ(a.connect(port_, std::string("/ws?token=") + kToken), 101u);
  a.send(Json{{"type", "ping"}, {"id", 5}});
  std::optional<Json> ack = a.read_type("ack");
  ASSERT_TRUE(ack.has_value());
  EXPECT_EQ((*ack)["id"], 5);
  EXPECT_EQ((*ack)["request"], "ping");

  a.send(Json{{"type", "dance"}, {"id", "q"}});
  std::optional<Json> error = a.read_type("error");
  ASSERT_TRUE(error.has_value());
  EXPECT_EQ((*error)["id"], "q");
  EXPECT_EQ((*error)["error"]["code"], "bad_request");

  a.send(Json{{"type", "target"}, {"target_m", {0.25, 0, 0}}, {"id", "t1"}, {"extra", 1}});
  error = a.read_type("error");
  ASSERT_TRUE(error.has_value());
  EXPECT_EQ((*error)["id"], "t1");
  EXPECT_THAT((*error)["error"]["message"].get<std::string>(), HasSubstr("\"extra\""));

  a.send(Json{{"type", "target"}, {"target_m", {0.25, 0, 0}}, {"id", "t2"}});
  ack = a.read_type("ack");
  ASSERT_TRUE(ack.has_value());
  EXPECT_EQ((*ack)["id"], "t2");
  EXPECT_TRUE(api_.called("post_target 0.250000"));

  a.send(Json{{"type", "estimator"}, {"estimator", "rbfnn"}, {"id", 9}});
  ack = a.read_type("ack");
  ASSERT_TRUE(ack.has_value());
  EXPECT_EQ((*ack)["id"], 9);
  EXPECT_TRUE(api_.called("put_estimator rbfnn"));
}

TEST_F(HttpServerTest, EventsReachEveryClientInOrder) {
  start();
  WsClient a;
  WsClient b;
  ASSERT_EQ(a.connect(port_, std::string("/ws?token=") + kToken), 101u);
  ASSERT_EQ(b.connect(port_, std::string("/ws?token=") + kToken), 101u);
  ASSERT_TRUE(a.read_type("hello"));
  ASSERT_TRUE(b.read_type("hello"));
  ASSERT_TRUE(eventually([&] { return server_->stats().ws_clients == 2; }));
  std::this_thread::sleep_for(50ms);  // both registered for broadcasts
  for (int i = 0; i < 5; ++i) api_.emit(Json{{"type", "event"}, {"event", "trial"}, {"n", i}});
  for (WsClient* client : {&a, &b}) {
    for (int i = 0; i < 5; ++i) {
      const std::optional<Json> event = client->read_type("event");
      ASSERT_TRUE(event.has_value());
      EXPECT_EQ((*event)["n"], i);
    }
  }
}

TEST_F(HttpServerTest, LeaseGivesOneOperatorControl) {
  start();
  WsClient a;
  WsClient b;
  ASSERT_EQ(a.connect(port_, std::string("/ws?token=") + kToken), 101u);
  ASSERT_EQ(b.connect(port_, std::string("/ws?token=") + kToken), 101u);
  ASSERT_TRUE(b.read_type("hello"));

  a.send(Json{{"type", "acquire"}, {"id", 1}});
  const std::optional<Json> granted = a.read_type("lease");
  ASSERT_TRUE(granted.has_value());
  EXPECT_EQ((*granted)["granted"], true);
  EXPECT_EQ((*granted)["id"], 1);
  const std::string holder = (*granted)["holder"].get<std::string>();
  const std::optional<Json> told = b.read_type("lease");
  ASSERT_TRUE(told.has_value());
  EXPECT_EQ((*told)["granted"], false);
  EXPECT_EQ((*told)["holder"], holder);

  // The other client and headless HTTP clients are refused control ...
  b.send(Json{{"type", "target"}, {"target_m", {0.1, 0, 0}}, {"id", "b1"}});
  const std::optional<Json> refused = b.read_type("error");
  ASSERT_TRUE(refused.has_value());
  EXPECT_EQ((*refused)["id"], "b1");
  EXPECT_EQ((*refused)["error"]["code"], "lease_held");
  b.send(Json{{"type", "acquire"}});
  EXPECT_EQ((*b.read_type("lease"))["granted"], false);
  const Response http_target = post("/api/target", R"({"target_m":[0.1,0,0]})");
  EXPECT_EQ(http_target.status, 409u);
  EXPECT_EQ(http_target.error_code(), "lease_held");
  EXPECT_EQ(http_request(port_, http::verb::put, "/api/gains", bearer(), R"({"kp":1})").status, 409u);
  EXPECT_EQ(post("/api/trials", R"({"name":"x","estimator":"integral"})").status, 409u);
  EXPECT_EQ(post("/api/estop/reset", "").status, 409u);
  EXPECT_FALSE(api_.called("post_target 0.100000"));
  // The holder's own HTTP requests carry its lease key; a wrong key is refused like none.
  ASSERT_TRUE((*granted)["key"].is_string());
  EXPECT_FALSE(told->contains("key"));
  Headers with_key = bearer();
  with_key.emplace_back("X-Softarm-Lease", (*granted)["key"].get<std::string>());
  EXPECT_EQ(post("/api/trials", R"({"name":"x","estimator":"integral"})", with_key).status / 100, 2u);
  Headers wrong_key = bearer();
  wrong_key.emplace_back("X-Softarm-Lease", "not-the-key");
  EXPECT_EQ(post("/api/target", R"({"target_m":[0.1,0,0]})", wrong_key).status, 409u);
  // ... but e-stop is always allowed, and reads go on.
  EXPECT_EQ(post("/api/estop", "").status, 200u);
  EXPECT_TRUE(api_.called("post_estop"));
  EXPECT_EQ(get("/api/state").status, 200u);
  EXPECT_TRUE(server_->stats().lease_held);

  a.send(Json{{"type", "target"}, {"target_m", {0.2, 0, 0}}, {"id", "a1"}});
  const std::optional<Json> ack = a.read_type("ack");
  ASSERT_TRUE(ack.has_value());
  EXPECT_EQ((*ack)["id"], "a1");
  EXPECT_TRUE(api_.called("post_target 0.200000"));

  // The holder disconnects: everyone hears the lease is free, and HTTP control works again.
  a.close();
  const std::optional<Json> released = b.read_type("lease");
  ASSERT_TRUE(released.has_value());
  EXPECT_EQ((*released)["granted"], false);
  EXPECT_TRUE((*released)["holder"].is_null());
  EXPECT_EQ(post("/api/target", R"({"target_m":[0.3,0,0]})").status, 200u);
  EXPECT_FALSE(server_->stats().lease_held);
}

TEST_F(HttpServerTest, LeaseEndsOnReleaseAndAfterSilence) {
  HttpServerOptions o = options();
  o.lease_timeout = 400ms;
  start(o);
  WsClient a;
  WsClient b;
  ASSERT_EQ(a.connect(port_, std::string("/ws?token=") + kToken), 101u);
  ASSERT_EQ(b.connect(port_, std::string("/ws?token=") + kToken), 101u);
  ASSERT_TRUE(b.read_type("hello"));

  // Released explicitly.
  a.send(Json{{"type", "acquire"}});
  ASSERT_EQ((*a.read_type("lease"))["granted"], true);
  a.send(Json{{"type", "release"}, {"id", 2}});
  EXPECT_EQ((*a.read_type("ack"))["id"], 2);
  EXPECT_TRUE((*a.read_type("lease"))["holder"].is_null());  // everyone hears it, the releaser too
  EXPECT_EQ(post("/api/target", R"({"target_m":[0.1,0,0]})").status, 200u);
  EXPECT_TRUE((*b.read_type("lease"))["holder"].is_string());
  EXPECT_TRUE((*b.read_type("lease"))["holder"].is_null());

  // Any message keeps it: pings every 100 ms for 1 s.
  a.send(Json{{"type", "acquire"}});
  ASSERT_EQ((*a.read_type("lease"))["granted"], true);
  for (int i = 0; i < 10; ++i) {
    std::this_thread::sleep_for(100ms);
    a.send(Json{{"type", "ping"}});
  }
  EXPECT_EQ(post("/api/target", R"({"target_m":[0.1,0,0]})").status, 409u);
  EXPECT_TRUE((*b.read_type("lease"))["holder"].is_string());

  // Silence for the timeout ends it, and the others are told.
  const auto silent_since = std::chrono::steady_clock::now();
  const std::optional<Json> event = b.read_type("lease", 2000ms);
  ASSERT_TRUE(event.has_value());
  EXPECT_TRUE((*event)["holder"].is_null());
  const auto waited = std::chrono::steady_clock::now() - silent_since;
  EXPECT_GE(waited, 250ms);
  EXPECT_LE(waited, 1500ms);
  EXPECT_EQ(post("/api/target", R"({"target_m":[0.2,0,0]})").status, 200u);
}

TEST_F(HttpServerTest, StalledClientIsDroppedWhileOthersKeepTheirRate) {
  api_.state_padding = 16 * 1024;  // fills a stalled client's buffers in well under a second
  HttpServerOptions o = options();
  o.ws_stall_timeout = 1000ms;
  start(o);
  WsClient stalled(4096);
  ASSERT_EQ(stalled.connect(port_, std::string("/ws?token=") + kToken), 101u);  // and never reads
  WsClient reader;
  ASSERT_EQ(reader.connect(port_, std::string("/ws?token=") + kToken), 101u);
  ASSERT_TRUE(reader.read_type("hello"));

  std::vector<std::chrono::steady_clock::time_point> arrivals;
  const auto start_time = std::chrono::steady_clock::now();
  while (std::chrono::steady_clock::now() - start_time < 3000ms) {
    const std::optional<Json> message = reader.read(1000ms);
    ASSERT_TRUE(message.has_value());
    if ((*message)["type"] == "state") arrivals.push_back(std::chrono::steady_clock::now());
  }
  ASSERT_GE(arrivals.size(), 10u);
  const double rate_hz = static_cast<double>(arrivals.size() - 1) /
                         std::chrono::duration<double>(arrivals.back() - arrivals.front()).count();
  // Absolute deadlines: never above the 50 Hz asked for; below it only by what a loaded machine
  // costs. The stall itself would show in the longest gap below.
  EXPECT_LE(rate_hz, 52.5);
  EXPECT_GE(rate_hz, 25.0);
  std::chrono::steady_clock::duration longest_gap{};
  for (std::size_t i = 1; i < arrivals.size(); ++i) longest_gap = std::max(longest_gap, arrivals[i] - arrivals[i - 1]);
  // A write blocked on the stalled client would show as a gap of the 1 s stall timeout; a loaded
  // machine alone gave up to 430 ms.
  EXPECT_LT(longest_gap, 800ms);

  EXPECT_TRUE(eventually([&] { return server_->stats().ws_dropped_stalled == 1; }, 3000ms));
  EXPECT_TRUE(eventually([&] { return server_->stats().ws_clients == 1; }, 1000ms));
  EXPECT_GT(server_->stats().ws_states_replaced, 0u);  // the stalled client's states were replaced, not queued
  EXPECT_THAT(get("/metrics").body, HasSubstr("softarm_ws_dropped_clients_total{reason=\"stalled\"} 1"));
}

TEST_F(HttpServerTest, TooManyQueuedEventsDropTheClient) {
  api_.state_padding = 16 * 1024;
  HttpServerOptions o = options();
  o.ws_stall_timeout = 20000ms;  // only the queue limit may act here
  o.ws_queue_limit = 4;
  start(o);
  WsClient stalled(4096);
  ASSERT_EQ(stalled.connect(port_, std::string("/ws?token=") + kToken), 101u);
  // Stalled once its states are being replaced rather than written.
  ASSERT_TRUE(eventually([&] { return server_->stats().ws_states_replaced > 5; }, 5000ms));
  for (int i = 0; i < 10; ++i) api_.emit(Json{{"type", "event"}, {"event", "trial"}, {"n", i}});
  EXPECT_TRUE(eventually([&] { return server_->stats().ws_dropped_overflow == 1; }, 2000ms));
  EXPECT_TRUE(eventually([&] { return server_->stats().ws_clients == 0; }, 2000ms));
}

TEST_F(HttpServerTest, StopsWithClientsConnectedAndOutlivesNothing) {
  start();
  WsClient a;
  ASSERT_EQ(a.connect(port_, std::string("/ws?token=") + kToken), 101u);
  ASSERT_TRUE(a.read_type("hello"));
  const auto before = std::chrono::steady_clock::now();
  server_->stop();
  server_->stop();
  EXPECT_LT(std::chrono::steady_clock::now() - before, 2000ms);
  EXPECT_FALSE(a.read(1000ms).has_value());
  server_.reset();
  // The callback registered with the Api outlives the server harmlessly.
  api_.emit(Json{{"type", "event"}, {"event", "estop"}});
}

TEST(HttpServerOptionsTest, RefusesBadOptions) {
  FakeApi api;
  HttpServerOptions o;
  EXPECT_THROW(HttpServer(api, o), std::invalid_argument);  // no token
  o.token = "has space";
  EXPECT_THROW(HttpServer(api, o), std::invalid_argument);
  o.token = generate_token();
  EXPECT_EQ(o.token.size(), 32u);
  o.state_rate_hz = 0;
  EXPECT_THROW(HttpServer(api, o), std::invalid_argument);
}

TEST_F(HttpServerTest, StartFailsOnAPortInUse) {
  start();
  HttpServerOptions o = options();
  o.port = port_;
  HttpServer second(api_, o);
  EXPECT_THROW(second.start(), boost::system::system_error);
  EXPECT_EQ(get("/api/health", {}).status, 200u);  // the first one is unaffected
}

// ---------------------------------------------------------------------------------------------
// E-stop lane, reply order and backpressure, connection limits, hardening

// A plain socket for requests no HTTP client would send: partial heads, silence.
class RawSocket {
 public:
  explicit RawSocket(std::uint16_t port) : fd_(::socket(AF_INET, SOCK_STREAM, 0)) {
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_port = htons(port);
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    connected_ = ::connect(fd_, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0;
  }
  ~RawSocket() { ::close(fd_); }
  RawSocket(const RawSocket&) = delete;
  RawSocket& operator=(const RawSocket&) = delete;

  bool connected() const { return connected_; }
  bool send(const std::string& text) {
    return ::send(fd_, text.data(), text.size(), MSG_NOSIGNAL) == static_cast<ssize_t>(text.size());
  }
  // What arrives until the server closes (closed = true) or timeout passes.
  std::string read_until_closed(std::chrono::milliseconds timeout, bool& closed) {
    std::string out;
    closed = false;
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      timeval tv{0, 20000};
      setsockopt(fd_, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
      char buffer[4096];
      const ssize_t n = ::recv(fd_, buffer, sizeof buffer, 0);
      if (n > 0) {
        out.append(buffer, static_cast<std::size_t>(n));
      } else if (n == 0 || (errno != EAGAIN && errno != EWOULDBLOCK)) {
        closed = true;
        break;
      }
    }
    return out;
  }

 private:
  int fd_;
  bool connected_ = false;
};

TEST_F(HttpServerTest, EstopIsAnsweredWhileEveryWorkerIsBusy) {
  HttpServerOptions o = options();
  o.worker_threads = 2;
  start(o);
  std::vector<std::future<Response>> renders;
  std::future<Response> state;
  std::future<Response> estop;
  // Opens the gate however the test ends, before the futures wait for their requests.
  struct Reopen {
    Gate& gate;
    ~Reopen() { gate.open(); }
  } reopen{api_.plot_gate};
  api_.plot_gate.close();
  for (int i = 0; i < 3; ++i)
    renders.push_back(std::async(std::launch::async, [&] { return get("/api/trials/1/plot.png?width=4000"); }));
  ASSERT_TRUE(api_.plot_gate.wait_for_waiting(2, 5000ms));  // both workers are drawing
  state = std::async(std::launch::async, [&] { return get("/api/state"); });

  estop = std::async(std::launch::async, [&] { return post("/api/estop", ""); });
  ASSERT_EQ(estop.wait_for(2000ms), std::future_status::ready) << "POST /api/estop waited for the busy workers";
  EXPECT_EQ(estop.get().status, 200u);
  WsClient ws;
  ASSERT_EQ(ws.connect(port_, std::string("/ws?token=") + kToken), 101u);
  ws.send(Json{{"type", "estop"}, {"id", "stop"}});
  const std::optional<Json> ack = ws.read_type("ack", 2000ms);
  ASSERT_TRUE(ack.has_value()) << "the WebSocket estop got no ack";
  EXPECT_EQ((*ack)["id"], "stop");
  EXPECT_EQ((*ack)["request"], "estop");
  EXPECT_EQ(api_.count("post_estop"), 2u);
  // WebSocket control messages have their own lane: the busy workers do not hold them up.
  ws.send(Json{{"type", "target"}, {"target_m", {0.1, 0, 0}}, {"id", "t"}});
  const std::optional<Json> target_ack = ws.read_type("ack", 2000ms);
  ASSERT_TRUE(target_ack.has_value());
  EXPECT_EQ((*target_ack)["id"], "t");
  EXPECT_NE(state.wait_for(0ms), std::future_status::ready);  // the pool really was full

  api_.plot_gate.open();
  EXPECT_EQ(state.get().status, 200u);
  for (auto& render : renders) EXPECT_EQ(render.get().status, 200u);
}

TEST_F(HttpServerTest, WebSocketRepliesKeepRequestOrderButTheEstopAckJumpsAhead) {
  start();
  WsClient ws;
  ASSERT_EQ(ws.connect(port_, std::string("/ws?token=") + kToken), 101u);
  ASSERT_TRUE(ws.read_type("hello"));
  api_.target_gate.close();
  ws.send(Json{{"type", "target"}, {"target_m", {0.2, 0, 0}}, {"id", "t"}});
  ws.send(Json{{"type", "ping"}, {"id", "p"}});
  ws.send(Json{{"type", "estop"}, {"id", "e"}});
  const std::optional<Json> first = ws.read_type("ack", 2000ms);
  api_.target_gate.open();
  const std::optional<Json> second = ws.read_type("ack", 2000ms);
  const std::optional<Json> third = ws.read_type("ack", 2000ms);
  ASSERT_TRUE(first && second && third);
  EXPECT_EQ((*first)["id"], "e");   // at once, although the target is still running
  EXPECT_EQ((*second)["id"], "t");  // then in request order: the ping waited for the target
  EXPECT_EQ((*third)["id"], "p");
}

TEST_F(HttpServerTest, PipelinedMessagesAreAllAnsweredNotDropped) {
  HttpServerOptions o = options();
  o.ws_reply_limit = 4;
  o.ws_queue_limit = 2;
  start(o);
  WsClient ws;
  ASSERT_EQ(ws.connect(port_, std::string("/ws?token=") + kToken), 101u);
  ASSERT_TRUE(ws.read_type("hello"));
  constexpr int kMessages = 100;
  for (int i = 0; i < kMessages; ++i)
    ws.send(i % 2 ? Json{{"type", "ping"}, {"id", i}} : Json{{"type", "target"}, {"target_m", {0.1, 0, 0}}, {"id", i}});
  for (int i = 0; i < kMessages; ++i) {
    const std::optional<Json> ack = ws.read_type("ack", 3000ms);
    ASSERT_TRUE(ack.has_value()) << "reply " << i;
    EXPECT_EQ((*ack)["id"], i);
  }
  // Events still fit beside the replies, and the client is still served.
  api_.emit(Json{{"type", "event"}, {"event", "trial"}, {"n", 1}});
  EXPECT_TRUE(ws.read_type("event", 2000ms).has_value());
  ws.send(Json{{"type", "ping"}, {"id", "last"}});
  EXPECT_EQ((*ws.read_type("ack", 2000ms))["id"], "last");
  EXPECT_GE(server_->stats().ws_read_pauses, 1u);
  EXPECT_EQ(server_->stats().ws_dropped_overflow, 0u);
}

TEST_F(HttpServerTest, HostHeaderMustNameThisServer) {
  HttpServerOptions o = options();
  o.allowed_hosts = {"Lab-PC"};
  start(o);
  const std::string port = std::to_string(port_);
  for (const std::string& host :
       std::vector<std::string>{"evil.example", "evil.example:" + port, "127.0.0.1.evil.example", "10.1.2.3",
                                "lab-pc.evil", "localhost:x", "[::1", "a b"}) {
    const Response res = get("/api/state", {{"Host", host}, {"Authorization", std::string("Bearer ") + kToken}});
    EXPECT_EQ(res.status, 421u) << host;
    if (res.status == 421u) {
      EXPECT_EQ(res.error_code(), "unknown_host") << host;
    }
    EXPECT_EQ(get("/", {{"Host", host}}).status, 421u) << host;
    EXPECT_FALSE(api_.called("post_estop"));
    EXPECT_EQ(post("/api/estop", "", {{"Host", host}, {"Authorization", std::string("Bearer ") + kToken}}).status,
              421u);
  }
  EXPECT_FALSE(api_.called("post_estop"));
  for (const std::string& host :
       std::vector<std::string>{"127.0.0.1", "127.0.0.1:" + port, "localhost", "LOCALHOST:" + port, "localhost.",
                                "[::1]:" + port, "127.0.0.2", "lab-pc", "lab-pc:8080"}) {
    EXPECT_EQ(get("/api/state", {{"Host", host}, {"Authorization", std::string("Bearer ") + kToken}}).status, 200u)
        << host;
  }
  // The page reached by a configured name may change state: its Origin is its own host.
  EXPECT_EQ(post("/api/estop", "",
                 {{"Host", "lab-pc:" + port},
                  {"Origin", "http://lab-pc:" + port},
                  {"Authorization", std::string("Bearer ") + kToken}})
                .status,
            200u);
  EXPECT_EQ(post("/api/estop", "",
                 {{"Host", "lab-pc:" + port},
                  {"Origin", "http://evil.example:" + port},
                  {"Authorization", std::string("Bearer ") + kToken}})
                .status,
            403u);
  EXPECT_THROW(HttpServer(api_,
                          [&] {
                            HttpServerOptions bad = options();
                            bad.allowed_hosts = {"no spaces"};
                            return bad;
                          }()),
               std::invalid_argument);
}

TEST_F(HttpServerTest, DashboardCarriesItsContentSecurityPolicy) {
  start();
  const Response page = get("/", {});
  EXPECT_EQ(page.status, 200u);
  const std::string csp = page.header("Content-Security-Policy");
  EXPECT_THAT(csp, HasSubstr("default-src 'none'"));
  EXPECT_THAT(csp, HasSubstr("script-src 'self'"));
  EXPECT_THAT(csp, HasSubstr("connect-src 'self'"));
  EXPECT_THAT(csp, HasSubstr("frame-ancestors 'none'"));
  EXPECT_THAT(csp, Not(HasSubstr("unsafe")));
  EXPECT_EQ(page.header("X-Frame-Options"), "DENY");
  EXPECT_THAT(get("/app.js", {}).header("Content-Security-Policy"), HasSubstr("frame-ancestors 'none'"));
  const Response api = get("/api/state");
  EXPECT_EQ(api.header("X-Frame-Options"), "DENY");
  EXPECT_THAT(api.header("Content-Security-Policy"), HasSubstr("frame-ancestors 'none'"));
}

TEST_F(HttpServerTest, SymlinksOutOfTheWebRootAreRefused) {
  std::filesystem::create_symlink(dir_ / "secret.txt", dir_ / "web" / "leak.txt");
  std::filesystem::create_symlink(dir_, dir_ / "web" / "up");
  std::filesystem::create_directories(dir_ / "web-other");
  write(dir_ / "web-other" / "x.txt", "TOP-SECRET-NEIGHBOUR");
  std::filesystem::create_symlink(dir_ / "web-other", dir_ / "web" / "neighbour");
  std::filesystem::create_symlink(dir_ / "web" / "app.js", dir_ / "web" / "alias.js");
  start();
  for (const std::string target : {"/leak.txt", "/up/secret.txt", "/neighbour/x.txt"}) {
    const Response res = get(target, {});
    EXPECT_EQ(res.status, 404u) << target;
    EXPECT_THAT(res.body, Not(HasSubstr("TOP-SECRET"))) << target;
  }
  const Response alias = get("/alias.js", {});  // a link inside the root is fine
  EXPECT_EQ(alias.status, 200u);
  EXPECT_EQ(alias.body, "console.log('hi');");
}

TEST_F(HttpServerTest, StabilityQueryTakesPlainDecimalsOnly) {
  start();
  for (const std::string value : {"0x10", "inf", "nan", "%201", "1%20", "1.", ".5", "+1", "1e", "1e999", "0.5px", ""}) {
    const Response res = get("/api/stability?kp=" + value);
    EXPECT_EQ(res.status, 422u) << value;
    if (res.status == 422u) {
      EXPECT_EQ(res.error_code(), "invalid_value") << value;
    }
  }
  EXPECT_FALSE(api_.called("stability_of kp=16.000000"));
  EXPECT_EQ(get("/api/stability?kp=2e-1").status, 200u);
  EXPECT_TRUE(api_.called("stability_of kp=0.200000"));
  EXPECT_EQ(get("/api/stability?kp=-1").status, 200u);  // a number: the Api judges it
  EXPECT_EQ(get("/api/stability?kI=1&ki=2").status, 400u);
}

TEST_F(HttpServerTest, TrialListIsPaged) {
  start();
  EXPECT_EQ(get("/api/trials").status, 200u);
  EXPECT_TRUE(api_.called("list_trials limit=200 before=none"));
  EXPECT_EQ(get("/api/trials?limit=5&before=9").status, 200u);
  EXPECT_TRUE(api_.called("list_trials limit=5 before=9"));
  EXPECT_EQ(get("/api/trials?limit=1000").status, 200u);
  EXPECT_TRUE(api_.called("list_trials limit=1000 before=none"));
  for (const char* query : {"limit=0", "limit=1001", "before=0", "limit=99999999999999999999"}) {
    const Response res = get(std::string("/api/trials?") + query);
    EXPECT_EQ(res.status, 422u) << query;
    if (res.status == 422u) {
      EXPECT_EQ(res.error_code(), "invalid_value") << query;
    }
  }
  for (const char* query :
       {"limit=abc", "limit=%2B5", "limit=-1", "before=-1", "limit=1.0", "limit=", "page=2", "before=0x10"}) {
    const Response res = get(std::string("/api/trials?") + query);
    EXPECT_EQ(res.status, 400u) << query;
    if (res.status == 400u) {
      EXPECT_EQ(res.error_code(), "bad_request") << query;
    }
  }
  EXPECT_EQ(api_.count("list_trials"), 3u);
}

TEST_F(HttpServerTest, ABodyWithoutTheTokenIsAnsweredFromItsHead) {
  start();
  RawSocket socket(port_);
  ASSERT_TRUE(socket.connected());
  // Announces 1000 bytes and sends one: answered at once, the body is never waited for.
  ASSERT_TRUE(
      socket.send("POST /api/target HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                  "Content-Length: 1000\r\n\r\n{"));
  bool closed = false;
  const auto before = std::chrono::steady_clock::now();
  const std::string answer = socket.read_until_closed(3000ms, closed);
  EXPECT_THAT(answer, HasSubstr("401"));
  EXPECT_TRUE(closed);
  EXPECT_LT(std::chrono::steady_clock::now() - before, 2000ms);
}

TEST_F(HttpServerTest, ASocketWithoutARequestHeadIsClosedAfterTheHeadTimeout) {
  HttpServerOptions o = options();
  o.http_head_timeout = 300ms;
  start(o);
  RawSocket silent(port_);
  RawSocket slow(port_);
  ASSERT_TRUE(silent.connected() && slow.connected());
  ASSERT_TRUE(slow.send("GET /api/health HTTP/1.1\r\n"));
  const auto before = std::chrono::steady_clock::now();
  std::thread trickle([&] {
    for (int i = 0; i < 20 && slow.send("X-A: b\r\n"); ++i) std::this_thread::sleep_for(50ms);
  });
  bool closed = false;
  EXPECT_EQ(silent.read_until_closed(3000ms, closed), "");
  EXPECT_TRUE(closed);
  EXPECT_EQ(slow.read_until_closed(3000ms, closed), "");
  EXPECT_TRUE(closed);
  trickle.join();
  EXPECT_LT(std::chrono::steady_clock::now() - before, 2000ms);
  EXPECT_TRUE(eventually([&] { return server_->stats().head_timeouts == 2; }));
  // A keep-alive connection gets the same time for its next head.
  EXPECT_EQ(get("/api/health", {}).status, 200u);
}

TEST_F(HttpServerTest, IdleSocketsMakeRoomForRequests) {
  HttpServerOptions o = options();
  o.max_connections = 16;
  o.max_idle_per_peer = 4;
  start(o);
  std::vector<std::unique_ptr<RawSocket>> idle;
  for (int i = 0; i < 40; ++i) idle.push_back(std::make_unique<RawSocket>(port_));
  // Every request gets in although the idle sockets outnumber the slots.
  for (int i = 0; i < 20; ++i) {
    EXPECT_EQ(get("/api/state").status, 200u) << i;
    EXPECT_EQ(post("/api/estop", "").status, 200u) << i;
  }
  EXPECT_TRUE(eventually([&] { return server_->stats().connections <= 4; }));
  EXPECT_GE(server_->stats().connections_evicted, 36u);
  EXPECT_EQ(server_->stats().connections_refused, 0u);
  // The server closed them (oldest first, as each newcomer arrived).
  bool closed = false;
  idle.front()->read_until_closed(500ms, closed);
  EXPECT_TRUE(closed);
}

TEST(ListenAddress, Parses) {
  EXPECT_EQ(parse_listen_address("127.0.0.1:8080"), std::make_pair(std::string("127.0.0.1"), std::uint16_t{8080}));
  EXPECT_EQ(parse_listen_address("[::1]:0"), std::make_pair(std::string("::1"), std::uint16_t{0}));
  EXPECT_EQ(parse_listen_address("localhost:9000"), std::make_pair(std::string("127.0.0.1"), std::uint16_t{9000}));
  EXPECT_FALSE(parse_listen_address("127.0.0.1").has_value());
  EXPECT_FALSE(parse_listen_address("127.0.0.1:70000").has_value());
  EXPECT_FALSE(parse_listen_address("example.com:80").has_value());
  EXPECT_FALSE(parse_listen_address("[::1]8080").has_value());
}

}  // namespace
}  // namespace softarm::server
