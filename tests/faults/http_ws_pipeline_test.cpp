// Issue 9 item 8 against a real `softarm serve`: a WebSocket client that pipelines its messages
// gets every answer, in order, and keeps its connection (backpressure, not a drop).
#include <gtest/gtest.h>

#include <string>

#include "tests/faults/http_load_support.hpp"
#include "tests/temp_dir.hpp"

namespace softarm::testing {
namespace {

using namespace std::chrono_literals;
using server::Json;

class HttpWsPipeline : public ::testing::Test {
 protected:
  void SetUp() override {
    serve_.emplace(dir_.file("t.db"), dir_.file("serve.log"), std::vector<std::string>{"--preset", "fma-1"});
    ASSERT_GT(serve_->port, 0) << serve_->log_text();
    ASSERT_EQ(ws_.connect(static_cast<std::uint16_t>(serve_->port), std::string("/ws?token=") + kServeToken), 101u);
    const std::optional<Json> hello = ws_.read_type("hello", 10s);
    ASSERT_TRUE(hello);
    rest_ = (*hello)["config"]["rest_tip_m"];
  }

  // Sends n messages without reading: pings, and targets (an Api call off the network thread).
  void burst(int n) {
    for (int i = 0; i < n; ++i)
      ws_.send(i % 2 ? Json{{"type", "ping"}, {"id", i}} : Json{{"type", "target"}, {"target_m", rest_}, {"id", i}});
  }
  // The answers to burst(n), in order; states in between are skipped.
  void expect_answers(int n) {
    int next = 0;
    while (next < n) {
      const std::optional<Json> m = ws_.read(5000ms);
      ASSERT_TRUE(m) << "connection lost after " << next << " of " << n << " answers";
      if ((*m)["type"] == "state" || (*m)["type"] == "event") continue;
      ASSERT_EQ((*m)["type"], "ack") << m->dump();
      ASSERT_EQ((*m)["id"], next);
      ++next;
    }
    ws_.send(Json{{"type", "ping"}, {"id", "after"}});
    const std::optional<Json> after = ws_.read_type("ack", 5000ms);
    ASSERT_TRUE(after);
    EXPECT_EQ((*after)["id"], "after");
  }

  const TempDir dir_{"softarm-http-pipeline"};
  std::optional<ServeProcess> serve_;
  WsClient ws_;
  Json rest_;
};

TEST_F(HttpWsPipeline, ABurstOf64MessagesIsAnsweredInOrder) {
  burst(64);
  expect_answers(64);
}

TEST_F(HttpWsPipeline, AClientThatReadsLateIsSlowedNotDropped) {
  burst(400);
  std::this_thread::sleep_for(500ms);  // busy elsewhere: the server must hold back, not give up
  expect_answers(400);
  const HttpResponse metrics = http(serve_->port, "GET", "/metrics");
  EXPECT_NE(metrics.body.find("softarm_ws_dropped_clients_total{reason=\"overflow\"} 0"), std::string::npos);
}

}  // namespace
}  // namespace softarm::testing
