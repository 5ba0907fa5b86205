// State to WebSocket clients with 32 clients on loopback (SPEC §9: p99 <= 5 ms at 50 Hz), and the
// control loop's timing error meanwhile with trial logging on, against a bare sleep_until loop
// measured in the same run. Latency = client receive time - the loop's publish time of that
// state (loop.stamp_s, steady clock: same process).
#include <benchmark/benchmark.h>

#include <algorithm>
#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/websocket.hpp>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <mutex>
#include <thread>
#include <vector>

#include "server/app.hpp"
#include "server/http_server.hpp"
#include "tests/bench/bare_loop.hpp"

namespace softarm {
namespace {

namespace beast = boost::beast;
namespace websocket = beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;
using Clock = std::chrono::steady_clock;

constexpr int kClients = 32;
constexpr auto kRun = std::chrono::seconds(3);

double now_s() { return std::chrono::duration<double>(Clock::now().time_since_epoch()).count(); }

void client(std::uint16_t port, std::vector<double>& latencies, std::mutex& m) {
  net::io_context ioc;
  websocket::stream<beast::tcp_stream> ws(ioc);
  beast::get_lowest_layer(ws).socket().connect({net::ip::make_address("127.0.0.1"), port});
  ws.handshake("127.0.0.1:" + std::to_string(port), "/ws?token=bench-token-123");
  std::vector<double> mine;
  const auto end = Clock::now() + kRun;
  beast::flat_buffer buffer;
  while (Clock::now() < end) {
    buffer.clear();
    beast::error_code ec;
    ws.read(buffer, ec);
    if (ec) break;
    const double received = now_s();
    const auto message = server::Json::parse(beast::buffers_to_string(buffer.data()));
    if (message["type"] == "state") mine.push_back(received - message["loop"]["stamp_s"].get<double>());
  }
  beast::error_code ignored;
  ws.close(websocket::close_code::normal, ignored);
  std::lock_guard lock(m);
  latencies.insert(latencies.end(), mine.begin(), mine.end());
}

void BM_StateTo32Clients(benchmark::State& state) {
  char pattern[] = "/tmp/softarm-wsbench-XXXXXX";
  const std::filesystem::path dir = mkdtemp(pattern);
  std::vector<double> latencies;
  server::LoopState before, after;
  {
    server::App app(server::AppOptions{"fma-2", "sim", dir / "b.db", 1.0, 50, {}});
    server::HttpServerOptions options;
    options.port = 0;
    options.token = "bench-token-123";
    options.max_ws_clients = 64;
    server::HttpServer http(app, options);
    const std::uint16_t port = http.start().port();
    server::TrialRequest trial;
    trial.name = "bench";
    trial.reset = false;
    app.post_trial(trial);  // logging on
    for (auto _ : state) {
      before = app.loop_state();
      std::mutex m;
      std::vector<std::thread> clients;
      for (int i = 0; i < kClients; ++i) clients.emplace_back(client, port, std::ref(latencies), std::ref(m));
      for (auto& c : clients) c.join();
      after = app.loop_state();
    }
    http.stop();
  }
  std::filesystem::remove_all(dir);
  std::sort(latencies.begin(), latencies.end());
  auto pct = [&](double p) {
    return latencies.empty() ? 0.0 : latencies[static_cast<std::size_t>(p * static_cast<double>(latencies.size() - 1))];
  };
  state.counters["p50_ms"] = 1e3 * pct(0.5);
  state.counters["p99_ms"] = 1e3 * pct(0.99);
  state.counters["max_ms"] = 1e3 * pct(1.0);
  state.counters["states"] = static_cast<double>(latencies.size());
  const double n = static_cast<double>(after.ticks - before.ticks);
  state.counters["loop_rms_us"] = 1e6 * std::sqrt((after.jitter_square_sum_s2 - before.jitter_square_sum_s2) / n);
  state.counters["loop_mean_us"] = 1e6 * (after.jitter_sum_s - before.jitter_sum_s) / n;
  state.counters["overruns"] = static_cast<double>(after.overruns - before.overruns);
}
BENCHMARK(BM_StateTo32Clients)->Iterations(1)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_BareSleepUntilSameRun(benchmark::State& state) {
  bench::Jitter jitter;
  for (auto _ : state) bench::bare_sleep_until_loop(kRun, jitter);
  state.counters["loop_rms_us"] = 1e6 * jitter.rms_s();
  state.counters["loop_mean_us"] = 1e6 * jitter.mean_s();
}
BENCHMARK(BM_BareSleepUntilSameRun)->Iterations(1)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace
}  // namespace softarm

BENCHMARK_MAIN();
