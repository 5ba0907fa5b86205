// E-stop round trip against a real `softarm serve` (issue 9, item 1: within 50 ms of arriving,
// whatever else runs), idle and under load in the same run: four 4000 px plot renders of a
// 600 k-sample trial in a loop, 300 idle sockets and a reconnecting slowloris (4 sockets), for
// about 8 s, longer than the 5 s head timeout. Over HTTP (POST /api/estop on a new connection,
// connect included) and over an open WebSocket ("estop" message to its ack). A short smoke run
// (--benchmark_min_time below 0.5) makes a smaller trial and fewer e-stops.
#include <benchmark/benchmark.h>

#include <memory>
#include <stdexcept>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

#include "tests/faults/http_load_support.hpp"
#include "tests/temp_dir.hpp"

namespace softarm {
namespace {

using namespace std::chrono_literals;
using testing::Clock;

bool quick = false;  // the CTest smoke run

struct Lab {
  testing::TempDir dir{"softarm-estop-bench"};
  std::unique_ptr<testing::ServeProcess> serve;

  Lab() {
    if (!testing::make_long_trial(SOFTARM_BIN, dir.file("t.db"), quick ? 60.0 : 600.0, dir.file("simulate.log")))
      throw std::runtime_error("softarm simulate failed");
    serve = std::make_unique<testing::ServeProcess>(dir.file("t.db"), dir.file("serve.log"),
                                                    std::vector<std::string>{"--preset", "paper-sim"});
    if (serve->port == 0) throw std::runtime_error("softarm serve did not start: " + serve->log_text());
  }
};

Lab& lab() {
  static Lab instance;
  return instance;
}

// n e-stops of each kind, alternating, a pair every 30 ms; latencies in ms.
void measure(benchmark::State& state, int n) {
  const int port = lab().serve->port;
  testing::WsEstop ws(port);
  if (!ws.connected()) return state.SkipWithError("no WebSocket");
  std::vector<double> http_ms;
  std::vector<double> ws_ms;
  int failed = 0;
  int over_50ms = 0;
  for (int i = 0; i < n; ++i) {
    const testing::TimedEstop h = testing::http_estop(port);
    const testing::TimedEstop w = ws.estop();
    failed += !h.ok + !w.ok;
    over_50ms += (h.ms > 50.0) + (w.ms > 50.0);
    http_ms.push_back(h.ms);
    ws_ms.push_back(w.ms);
    std::this_thread::sleep_for(30ms);
  }
  state.counters["http_p50_ms"] = testing::percentile(http_ms, 0.5);
  state.counters["http_p99_ms"] = testing::percentile(http_ms, 0.99);
  state.counters["http_max_ms"] = testing::percentile(http_ms, 1.0);
  state.counters["ws_p50_ms"] = testing::percentile(ws_ms, 0.5);
  state.counters["ws_p99_ms"] = testing::percentile(ws_ms, 0.99);
  state.counters["ws_max_ms"] = testing::percentile(ws_ms, 1.0);
  state.counters["estops"] = 2.0 * n;
  state.counters["over_50ms"] = over_50ms;
  state.counters["failed"] = failed;
}

void BM_EstopIdle(benchmark::State& state) {
  for (auto _ : state) measure(state, quick ? 10 : 250);
}
BENCHMARK(BM_EstopIdle)->Iterations(1)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_EstopUnderLoad(benchmark::State& state) {
  const int port = lab().serve->port;
  for (auto _ : state) {
    testing::PlotRenders renders(port, 4);
    testing::IdleSockets idle(port, 300);
    testing::Slowloris slowloris(port, 4, 200ms);
    std::this_thread::sleep_for(300ms);  // the renders are under way
    measure(state, quick ? 10 : 250);
    state.counters["renders_in_flight_at_end"] = renders.in_flight();
    state.counters["renders_done"] = renders.done();
    state.counters["slowloris_connections"] = slowloris.connections();
    slowloris.stop();
    renders.stop();
    state.counters["idle_closed_by_server"] = idle.closed_by_server(10ms);
  }
}
BENCHMARK(BM_EstopUnderLoad)->Iterations(1)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace
}  // namespace softarm

int main(int argc, char** argv) {
  constexpr std::string_view kMinTime = "--benchmark_min_time=";
  for (int i = 1; i < argc; ++i) {
    const std::string_view arg = argv[i];
    if (arg.starts_with(kMinTime)) softarm::quick = std::stod(std::string(arg.substr(kMinTime.size()))) < 0.5;
  }
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
