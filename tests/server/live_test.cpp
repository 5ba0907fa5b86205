// The real App behind the real transport on an ephemeral loopback port: a WebSocket client takes
// the lease, moves the target and watches the stream converge; a second client is view-only.
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <optional>

#include "control/presets.hpp"
#include "server/app.hpp"
#include "server/http_server.hpp"
#include "tests/closed_loop/reach_support.hpp"
#include "tests/server/ws_client.hpp"
#include "tests/temp_dir.hpp"

namespace softarm::server {
namespace {

using namespace std::chrono_literals;

using testing::WsClient;

TEST(Live, OperatorMovesTheTargetAndWatchesTheTipConvergeAViewerCannot) {
  const testing::TempDir dir("softarm-live");  // outlives the App, which keeps its database open
  App app(AppOptions{"fma-1", "sim", dir.file("t.db"), 4.0, 50, {}});
  HttpServerOptions options;
  options.port = 0;
  options.token = "live-test-token";
  HttpServer server(app, options);
  const std::uint16_t port = server.start().port();

  WsClient op;
  ASSERT_EQ(op.connect(port, "/ws?token=live-test-token"), 101u);
  const std::optional<Json> hello = op.read_type("hello");
  ASSERT_TRUE(hello);
  EXPECT_EQ((*hello)["config"]["preset"], "fma-1");
  EXPECT_EQ((*hello)["state"]["type"], "state");
  // states at ~50 Hz
  const auto t0 = std::chrono::steady_clock::now();
  int states = 0;
  while (std::chrono::steady_clock::now() - t0 < 1s) states += op.read_type("state").has_value();
  EXPECT_GE(states, 35);

  op.send(Json{{"type", "acquire"}, {"id", 1}});
  const std::optional<Json> lease = op.read_type("lease");
  ASSERT_TRUE(lease);
  EXPECT_TRUE((*lease)["granted"].get<bool>());

  const control::Preset preset = *control::find_preset("fma-1");
  const control::Vec3 target = testing::model_tip(preset, 0.8, 0.4);
  op.send(Json{{"type", "target"}, {"id", "t1"}, {"target_m", {target.x(), target.y(), target.z()}}});
  std::optional<Json> ack;
  for (int i = 0; i < 200 && !ack; ++i) {
    std::optional<Json> m = op.read();
    ASSERT_TRUE(m);
    if ((*m)["type"] == "ack" || (*m)["type"] == "error") ack = m;
  }
  ASSERT_TRUE(ack);
  EXPECT_EQ((*ack)["type"], "ack") << ack->dump();
  EXPECT_EQ((*ack)["id"], "t1");

  // a viewer: its control requests are refused while the operator holds the lease
  WsClient viewer;
  ASSERT_EQ(viewer.connect(port, "/ws?token=live-test-token"), 101u);
  ASSERT_TRUE(viewer.read_type("hello"));
  viewer.send(Json{{"type", "target"}, {"id", 9}, {"target_m", {target.x(), target.y(), target.z()}}});
  const std::optional<Json> refused = viewer.read_type("error");
  ASSERT_TRUE(refused);
  EXPECT_EQ((*refused)["error"]["code"], "lease_held");
  EXPECT_EQ((*refused)["id"], 9);

  // the tip converges on the stream (measured tip, 4x real time)
  double error = 1.0;
  const auto deadline = std::chrono::steady_clock::now() + 8s;
  while (std::chrono::steady_clock::now() < deadline && error > 1e-3) {
    const std::optional<Json> s = op.read_type("state");
    ASSERT_TRUE(s);
    const Json& tip = (*s)["tip_m"];
    error = std::hypot(tip[0].get<double>() - target.x(), tip[2].get<double>() - target.z());
  }
  EXPECT_LE(error, 1e-3);
  op.close();
  viewer.close();
  server.stop();
}

}  // namespace
}  // namespace softarm::server
