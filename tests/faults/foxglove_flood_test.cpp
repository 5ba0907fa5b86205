// The e-stop path against a real `softarm serve` while Foxglove clients do their worst: one
// subscribed to every channel and never reading (stalled), two pipelining setParameters and
// published targets without reading their answers. A /ws e-stop and a REST e-stop still get
// through at once, and the stalled client is dropped.
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <exception>
#include <string>
#include <thread>
#include <vector>

#include "tests/server/serve_support.hpp"
#include "tests/server/ws_client.hpp"
#include "tests/temp_dir.hpp"

namespace softarm::testing {
namespace {

using namespace std::chrono_literals;
using server::Json;

const Headers kSubprotocol = {{"Sec-WebSocket-Protocol", "foxglove.websocket.v1"}};

std::string client_message(std::uint32_t channel, const std::string& payload) {
  std::string out(5, '\0');
  out[0] = 0x01;
  for (int i = 0; i < 4; ++i) out[1 + i] = static_cast<char>(channel >> (8 * i));
  return out + payload;
}

TEST(FoxgloveFlood, EStopsGetThroughWhileFoxgloveClientsFloodAndStall) {
  const TempDir dir("softarm-foxglove-flood");
  ServeProcess serve(dir.file("t.db"), dir.file("serve.log"), {"--preset", "fma-1"});
  struct LogOnFailure {
    ServeProcess& serve;
    ~LogOnFailure() {
      if (::testing::Test::HasFailure()) std::cout << serve.log_text().substr(0, 4000);
    }
  } log_on_failure{serve};
  ASSERT_GT(serve.port, 0) << serve.log_text();
  const auto port = static_cast<std::uint16_t>(serve.port);
  const std::string url = std::string("/foxglove?token=") + kServeToken;

  WsClient stalled(4096);
  ASSERT_EQ(stalled.connect(port, url, kSubprotocol), 101u);
  Json subscriptions = Json::array();
  for (int c = 1; c <= 5; ++c) subscriptions.push_back(Json{{"id", c}, {"channelId", c}});
  stalled.send(Json{{"op", "subscribe"}, {"subscriptions", subscriptions}});

  WsClient operator_ws;
  ASSERT_EQ(operator_ws.connect(port, std::string("/ws?token=") + kServeToken), 101u);
  const std::optional<Json> hello = operator_ws.read_type("hello", 10s);
  ASSERT_TRUE(hello);
  const Json rest = (*hello)["config"]["rest_tip_m"];
  const double kp = (*hello)["config"]["gains"]["kp"].get<double>();

  std::atomic<bool> stop{false};
  std::atomic<int> sent{0};
  std::vector<std::thread> flooders;
  // Joined however the test ends (an ASSERT returns early).
  struct Joiner {
    std::atomic<bool>& stop;
    std::vector<std::thread>& threads;
    ~Joiner() {
      stop = true;
      for (std::thread& t : threads)
        if (t.joinable()) t.join();
    }
  } joiner{stop, flooders};
  for (int f = 0; f < 2; ++f) {
    flooders.emplace_back([&, f] {
      WsClient flood;
      if (flood.connect(port, url, kSubprotocol) != 101u) return;
      try {
        flood.send(Json{{"op", "advertise"},
                        {"channels", Json::array({Json{{"id", 1},
                                                       {"topic", "/softarm/cmd/target"},
                                                       {"encoding", "json"},
                                                       {"schemaName", "foxglove.Point3"}}})}});
        const std::string target = Json{{"target_m", rest}}.dump();
        for (int i = 0; !stop && i < 2000; ++i) {
          if (i % 2) {
            flood.send(Json{{"op", "setParameters"},
                            {"id", std::to_string(f * 10000 + i)},
                            {"parameters", Json::array({Json{{"name", "gains.kp"}, {"value", kp}}})}});
          } else {
            flood.send_binary(client_message(1, target));
          }
          ++sent;
        }
      } catch (const std::exception&) {
        // dropped for not reading: what the server should do
      }
    });
  }
  // The flood and the stall under way; the operator reads its stream meanwhile, as the dashboard
  // does (the flood's gains events reach it too).
  const auto flood_start = std::chrono::steady_clock::now();
  while (std::chrono::steady_clock::now() - flood_start < 1500ms) ASSERT_TRUE(operator_ws.read(1000ms));

  const auto ws_start = std::chrono::steady_clock::now();
  operator_ws.send(Json{{"type", "estop"}, {"id", "stop"}});
  std::optional<Json> ack;
  while (!ack) {
    std::optional<Json> m = operator_ws.read(5000ms);
    ASSERT_TRUE(m) << "no e-stop ack";
    if ((*m)["type"] == "ack" && (*m)["id"] == "stop") ack = m;
  }
  const auto ws_latency = std::chrono::steady_clock::now() - ws_start;

  const auto rest_start = std::chrono::steady_clock::now();
  const HttpResponse rest_stop = http(serve.port, "POST", "/api/estop");
  const auto rest_latency = std::chrono::steady_clock::now() - rest_start;
  EXPECT_EQ(rest_stop.status, 200) << rest_stop.body;

  std::cout << "[ measured ] during the flood (" << sent.load() << " messages sent): /ws e-stop ack "
            << std::chrono::duration<double, std::milli>(ws_latency).count() << " ms, REST e-stop "
            << std::chrono::duration<double, std::milli>(rest_latency).count() << " ms\n";
  // Bounds that mean a fault, not a timing claim: an e-stop waiting behind the Foxglove clients'
  // lane jobs or writes would take seconds (the stall timeout is 2 s).
  EXPECT_LT(ws_latency, 1000ms);
  EXPECT_LT(rest_latency, 1000ms);
  // The loop acts on the e-stop at its next tick.
  std::string state;
  for (int i = 0; i < 100 && state.find("\"mode\":\"estop\"") == std::string::npos; ++i) {
    if (i > 0) std::this_thread::sleep_for(10ms);
    state = http(serve.port, "GET", "/api/state").body;
  }
  EXPECT_NE(state.find("\"mode\":\"estop\""), std::string::npos) << state.substr(0, 200);

  stop = true;
  for (std::thread& t : flooders) t.join();
  // the stalled client is gone
  bool dropped = false;
  for (int i = 0; i < 100 && !dropped; ++i) {
    dropped =
        http(serve.port, "GET", "/metrics").body.find("softarm_foxglove_dropped_clients_total{reason=\"stalled\"} 0") ==
        std::string::npos;
    if (!dropped) std::this_thread::sleep_for(50ms);
  }
  EXPECT_TRUE(dropped) << http(serve.port, "GET", "/metrics").body;
}

}  // namespace
}  // namespace softarm::testing
