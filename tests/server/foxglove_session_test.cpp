// /foxglove (foxglove.websocket.v1) on the real App behind the real transport, an ephemeral
// loopback port: the handshake's rules, serverInfo and the advertisement, subscriptions and their
// binary frames at the state rate, status messages for bad requests, a stalled client dropped
// while another keeps its frames, parameters through the REST checks, and the lease.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "control/presets.hpp"
#include "server/app.hpp"
#include "server/http_server.hpp"
#include "tests/closed_loop/reach_support.hpp"
#include "tests/server/ws_client.hpp"
#include "tests/temp_dir.hpp"

namespace softarm::server {
namespace {

using namespace std::chrono_literals;
using ::testing::HasSubstr;
using ::testing::StartsWith;
using testing::WsClient;

constexpr const char* kToken = "foxglove-test-token";
const testing::Headers kSubprotocol = {{"Sec-WebSocket-Protocol", "foxglove.websocket.v1"}};

std::uint32_t le32(const std::string& data, std::size_t at) {
  std::uint32_t v = 0;
  for (int i = 0; i < 4; ++i) v |= static_cast<std::uint32_t>(static_cast<unsigned char>(data[at + i])) << (8 * i);
  return v;
}

std::uint64_t le64(const std::string& data, std::size_t at) {
  std::uint64_t v = 0;
  for (int i = 0; i < 8; ++i) v |= static_cast<std::uint64_t>(static_cast<unsigned char>(data[at + i])) << (8 * i);
  return v;
}

std::string client_message(std::uint32_t channel, const std::string& payload) {
  std::string out(5, '\0');
  out[0] = 0x01;
  for (int i = 0; i < 4; ++i) out[1 + i] = static_cast<char>(channel >> (8 * i));
  return out + payload;
}

bool eventually(const std::function<bool()>& condition, std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < deadline) {
    if (condition()) return true;
    std::this_thread::sleep_for(10ms);
  }
  return condition();
}

class FoxgloveTest : public ::testing::Test {
 protected:
  void start(HttpServerOptions options = {}) {
    app_.emplace(AppOptions{"fma-1", "sim", dir_.file("t.db"), 4.0, 50, {}});
    options.port = 0;
    options.token = kToken;
    server_.emplace(*app_, options);
    port_ = server_->start().port();
  }
  void TearDown() override {
    if (server_) server_->stop();
  }

  std::string url(const std::string& query = "") const { return std::string("/foxglove?token=") + kToken + query; }

  // Connected, with serverInfo and the advertisement read.
  struct Fox {
    WsClient ws;
    Json info;
    Json channels;
    explicit Fox(int receive_buffer = 0) : ws(receive_buffer) {}
  };
  void open(Fox& fox, const std::string& query = "") {
    ASSERT_EQ(fox.ws.connect(port_, url(query), kSubprotocol), 101u);
    const std::optional<Json> info = next_json(fox);
    ASSERT_TRUE(info);
    fox.info = *info;
    const std::optional<Json> advertise = next_json(fox);
    ASSERT_TRUE(advertise);
    ASSERT_EQ((*advertise)["op"], "advertise");
    fox.channels = (*advertise)["channels"];
  }
  static std::uint32_t channel_id(const Fox& fox, const std::string& topic) {
    for (const Json& c : fox.channels)
      if (c["topic"] == topic) return c["id"].get<std::uint32_t>();
    ADD_FAILURE() << "no channel " << topic;
    return 0;
  }
  // The next text message, past binary frames.
  static std::optional<Json> next_json(Fox& fox, std::chrono::milliseconds timeout = 3000ms) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      std::optional<WsClient::Frame> frame = fox.ws.read_frame(timeout);
      if (!frame) return std::nullopt;
      if (!frame->binary) return Json::parse(frame->data);
    }
    return std::nullopt;
  }
  // The next text message with this op.
  static std::optional<Json> next_op(Fox& fox, const std::string& op, std::chrono::milliseconds timeout = 3000ms) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      std::optional<Json> message = next_json(fox, timeout);
      if (!message) return std::nullopt;
      if ((*message)["op"] == op) return message;
    }
    return std::nullopt;
  }
  // The next message data frame of this subscription: its stamp and payload.
  struct Data {
    std::uint64_t stamp_ns = 0;
    Json payload;
  };
  static std::optional<Data> next_data(Fox& fox, std::uint32_t subscription,
                                       std::chrono::milliseconds timeout = 3000ms) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      std::optional<WsClient::Frame> frame = fox.ws.read_frame(timeout);
      if (!frame) return std::nullopt;
      if (!frame->binary || frame->data.size() < 13 || frame->data[0] != 0x01) continue;
      if (le32(frame->data, 1) != subscription) continue;
      return Data{le64(frame->data, 5), Json::parse(frame->data.substr(13))};
    }
    return std::nullopt;
  }
  void subscribe(Fox& fox, std::uint32_t id, std::uint32_t channel) {
    fox.ws.send(Json{{"op", "subscribe"}, {"subscriptions", Json::array({Json{{"id", id}, {"channelId", channel}}})}});
  }

  testing::TempDir dir_{"softarm-foxglove"};  // outlives the App, which keeps its database open
  std::optional<App> app_;
  std::optional<HttpServer> server_;
  std::uint16_t port_ = 0;
};

TEST_F(FoxgloveTest, TheHandshakeNeedsTheSubprotocolTheTokenAndOurOrigin) {
  start();
  WsClient plain;
  EXPECT_EQ(plain.connect(port_, url()), 400u);
  EXPECT_THAT(plain.response_body(), HasSubstr("foxglove.websocket.v1"));
  EXPECT_EQ(WsClient().connect(port_, "/foxglove", kSubprotocol), 401u);
  EXPECT_EQ(WsClient().connect(port_, "/foxglove?token=wrong-token", kSubprotocol), 401u);
  testing::Headers foreign = kSubprotocol;
  foreign.emplace_back("Origin", "http://evil.example");
  EXPECT_EQ(WsClient().connect(port_, url(), foreign), 403u);

  WsClient ok;
  ASSERT_EQ(ok.connect(port_, url(), kSubprotocol), 101u);
  EXPECT_EQ(ok.response_header("Sec-WebSocket-Protocol"), "foxglove.websocket.v1");
  // among other subprotocols offered
  WsClient listed;
  EXPECT_EQ(listed.connect(port_, url(), {{"Sec-WebSocket-Protocol", "other, foxglove.websocket.v1"}}), 101u);
  // bearer instead of the query
  WsClient bearer;
  testing::Headers with_bearer = kSubprotocol;
  with_bearer.emplace_back("Authorization", std::string("Bearer ") + kToken);
  EXPECT_EQ(bearer.connect(port_, "/foxglove", with_bearer), 101u);
}

TEST_F(FoxgloveTest, ServerInfoAdvertiseAndSubscribedFramesAtTheStateRate) {
  start();
  Fox fox;
  open(fox);
  EXPECT_EQ(fox.info["op"], "serverInfo");
  EXPECT_THAT(fox.info["name"].get<std::string>(), StartsWith("softarm "));
  EXPECT_THAT(fox.info["name"].get<std::string>(), HasSubstr("(fma-1)"));
  EXPECT_EQ(fox.info["capabilities"], Json::array({"clientPublish", "parameters", "parametersSubscribe", "time"}));
  EXPECT_EQ(fox.info["supportedEncodings"], Json::array({"json"}));
  EXPECT_EQ(fox.info["metadata"]["preset"], "fma-1");
  EXPECT_EQ(fox.info["metadata"]["plant"], "sim");
  EXPECT_TRUE(fox.info["sessionId"].is_string());
  ASSERT_EQ(fox.channels.size(), 5u);
  EXPECT_EQ(fox.channels[0]["topic"], "/softarm/state");
  EXPECT_EQ(fox.channels[0]["schemaName"], "softarm.State");
  EXPECT_EQ(fox.channels[0]["encoding"], "json");
  EXPECT_EQ(fox.channels[0]["schemaEncoding"], "jsonschema");

  subscribe(fox, 7, channel_id(fox, "/softarm/state"));
  std::vector<std::uint64_t> stamps;
  std::vector<std::chrono::steady_clock::time_point> arrivals;
  int times = 0;
  const auto t0 = std::chrono::steady_clock::now();
  while (std::chrono::steady_clock::now() - t0 < 2s) {
    std::optional<WsClient::Frame> frame = fox.ws.read_frame(1000ms);
    ASSERT_TRUE(frame);
    ASSERT_TRUE(frame->binary) << frame->data;
    if (frame->data[0] == 0x02) {
      ++times;
      continue;
    }
    ASSERT_EQ(frame->data[0], 0x01);
    ASSERT_EQ(le32(frame->data, 1), 7u) << "only the subscription asked for";
    stamps.push_back(le64(frame->data, 5));
    arrivals.push_back(std::chrono::steady_clock::now());
    const Json state = Json::parse(frame->data.substr(13));
    EXPECT_FALSE(state.contains("type"));
    EXPECT_EQ(stamps.back(), static_cast<std::uint64_t>(std::llround(state["t_s"].get<double>() * 1e9)));
  }
  ASSERT_GE(stamps.size(), 10u);
  for (std::size_t i = 1; i < stamps.size(); ++i) EXPECT_GT(stamps[i], stamps[i - 1]);
  const double rate_hz = static_cast<double>(arrivals.size() - 1) /
                         std::chrono::duration<double>(arrivals.back() - arrivals.front()).count();
  std::cout << "[ measured ] /softarm/state at " << rate_hz << " Hz, " << times << " time messages in 2 s\n";
  EXPECT_LE(rate_hz, 52.5);
  EXPECT_GE(rate_hz, 25.0);
  EXPECT_GE(times, 50);

  // unsubscribed: no more frames of it (time messages go on)
  fox.ws.send(Json{{"op", "unsubscribe"}, {"subscriptionIds", {7}}});
  EXPECT_FALSE(next_data(fox, 7, 300ms).has_value() && next_data(fox, 7, 500ms).has_value());
}

TEST_F(FoxgloveTest, TheWorkspaceComesOnceWhenTheSceneIsSubscribedThenTheArm) {
  start();
  Fox fox;
  open(fox);
  subscribe(fox, 3, channel_id(fox, "/softarm/scene"));
  const std::optional<Data> first = next_data(fox, 3);
  ASSERT_TRUE(first);
  int workspaces = 0;
  int arms = 0;
  std::optional<Data> scene = first;
  const auto t0 = std::chrono::steady_clock::now();
  while (scene && std::chrono::steady_clock::now() - t0 < 1s) {
    const Json& entity = scene->payload["entities"][0];
    if (entity["id"] == "workspace") {
      ++workspaces;
      EXPECT_GT(entity["spheres"].size(), 100u);
      EXPECT_LE(entity["spheres"].size(), 1000u);  // decimated: one message a slow link takes in time
    } else {
      ASSERT_EQ(entity["id"], "arm");
      ++arms;
      EXPECT_EQ(entity["lines"].size(), 1u);    // fma-1: one backbone
      EXPECT_EQ(entity["spheres"].size(), 2u);  // the tip and the target
    }
    scene = next_data(fox, 3);
  }
  EXPECT_EQ(workspaces, 1);
  EXPECT_GE(arms, 20);
}

TEST_F(FoxgloveTest, BadRequestsGetAStatusAndTheConnectionStays) {
  start();
  Fox fox;
  open(fox);
  fox.ws.send_text("not json");
  std::optional<Json> status = next_op(fox, "status");
  ASSERT_TRUE(status);
  EXPECT_EQ((*status)["level"], 2);
  EXPECT_THAT((*status)["message"].get<std::string>(), StartsWith("bad_json"));

  fox.ws.send(Json{{"op", "fly"}});
  status = next_op(fox, "status");
  ASSERT_TRUE(status);
  EXPECT_THAT((*status)["message"].get<std::string>(), StartsWith("bad_request: unknown op \"fly\""));

  subscribe(fox, 1, 99);
  status = next_op(fox, "status");
  ASSERT_TRUE(status);
  EXPECT_EQ((*status)["level"], 2);
  EXPECT_THAT((*status)["message"].get<std::string>(), StartsWith("unknown_channel"));

  subscribe(fox, 1, channel_id(fox, "/softarm/tip"));
  subscribe(fox, 1, channel_id(fox, "/softarm/target"));  // the id is in use
  status = next_op(fox, "status");
  ASSERT_TRUE(status);
  EXPECT_THAT((*status)["message"].get<std::string>(), HasSubstr("subscription id 1 is in use"));

  fox.ws.send_binary(std::string("\x07", 1));
  status = next_op(fox, "status");
  ASSERT_TRUE(status);
  EXPECT_THAT((*status)["message"].get<std::string>(), HasSubstr("unknown binary opcode"));
  fox.ws.send_binary(client_message(5, "{}"));  // not advertised
  status = next_op(fox, "status");
  ASSERT_TRUE(status);
  EXPECT_THAT((*status)["message"].get<std::string>(), HasSubstr("not advertised"));
  fox.ws.send(Json{{"op", "advertise"},
                   {"channels", Json::array({Json{
                                    {"id", 3}, {"topic", "/elsewhere"}, {"encoding", "json"}, {"schemaName", "x"}}})}});
  status = next_op(fox, "status");
  ASSERT_TRUE(status);
  EXPECT_THAT((*status)["message"].get<std::string>(), HasSubstr("/softarm/cmd/target"));

  // still connected: the tip's frames come, as foxglove.PoseInFrame
  const std::optional<Data> tip = next_data(fox, 1);
  ASSERT_TRUE(tip);
  EXPECT_EQ(tip->payload["frame_id"], "base");
  EXPECT_TRUE(tip->payload["pose"]["position"].contains("x"));
}

TEST_F(FoxgloveTest, AStalledClientIsDroppedAndTheOthersKeepTheirFrames) {
  HttpServerOptions options;
  options.ws_stall_timeout = 1000ms;
  start(options);
  // Subscribed to everything and never reading: the workspace scene alone fills its buffers.
  Fox stalled(4096);
  open(stalled);
  for (std::uint32_t c = 1; c <= 5; ++c) subscribe(stalled, c, c);
  Fox reader;
  open(reader);
  subscribe(reader, 1, channel_id(reader, "/softarm/state"));

  std::vector<std::chrono::steady_clock::time_point> arrivals;
  const auto t0 = std::chrono::steady_clock::now();
  while (std::chrono::steady_clock::now() - t0 < 3000ms) {
    ASSERT_TRUE(next_data(reader, 1, 1000ms));
    arrivals.push_back(std::chrono::steady_clock::now());
  }
  ASSERT_GE(arrivals.size(), 10u);
  const double rate_hz = static_cast<double>(arrivals.size() - 1) /
                         std::chrono::duration<double>(arrivals.back() - arrivals.front()).count();
  std::chrono::steady_clock::duration longest_gap{};
  for (std::size_t i = 1; i < arrivals.size(); ++i) longest_gap = std::max(longest_gap, arrivals[i] - arrivals[i - 1]);
  std::cout << "[ measured ] reader at " << rate_hz << " Hz beside a stalled client, longest gap "
            << std::chrono::duration<double, std::milli>(longest_gap).count() << " ms\n";
  EXPECT_GE(rate_hz, 25.0);
  // A write that waited for the stalled client would show as a gap of its 1 s stall timeout.
  EXPECT_LT(longest_gap, 800ms);
  EXPECT_TRUE(eventually([&] { return server_->stats().foxglove_dropped_stalled == 1; }, 3000ms));
  EXPECT_TRUE(eventually([&] { return server_->stats().ws_clients == 1; }, 1000ms));
  EXPECT_GT(server_->stats().foxglove_replaced, 0u);   // its frames were replaced, not queued
  EXPECT_EQ(server_->stats().ws_dropped_stalled, 0u);  // /ws's counters are its own
}

TEST_F(FoxgloveTest, AnUnstableGainIsRefusedAndLeftUnchanged) {
  start();
  Fox fox;
  open(fox);
  const double alpha = app_->config()["gains"]["alpha"].get<double>();
  fox.ws.send(Json{{"op", "setParameters"},
                   {"id", "s1"},
                   {"parameters", Json::array({Json{{"name", "gains.alpha"}, {"value", 100.0}}})}});
  const std::optional<Json> status = next_op(fox, "status");
  ASSERT_TRUE(status);
  EXPECT_EQ((*status)["level"], 2);
  EXPECT_EQ((*status)["id"], "s1");
  EXPECT_THAT((*status)["message"].get<std::string>(), StartsWith("unstable_gains: gains.alpha: "));
  EXPECT_THAT((*status)["message"].get<std::string>(), HasSubstr("failing: "));
  const std::optional<Json> values = next_op(fox, "parameterValues");
  ASSERT_TRUE(values);
  EXPECT_EQ((*values)["id"], "s1");
  EXPECT_EQ((*values)["parameters"][0]["value"].get<double>(), alpha);
  EXPECT_EQ(app_->config()["gains"]["alpha"].get<double>(), alpha);

  // a stable one is applied, and a client subscribed to it hears of it
  Fox watcher;
  open(watcher);
  watcher.ws.send(Json{{"op", "subscribeParameterUpdates"}, {"parameterNames", {"gains.ki"}}});
  watcher.ws.send(Json{{"op", "getParameters"}, {"id", "sync"}, {"parameterNames", Json::array()}});
  const std::optional<Json> all = next_op(watcher, "parameterValues");  // the subscription is in place
  ASSERT_TRUE(all);
  EXPECT_EQ((*all)["parameters"].size(), 9u);
  const double ki = app_->config()["gains"]["ki"].get<double>() * 1.1;
  fox.ws.send(Json{
      {"op", "setParameters"}, {"id", "s2"}, {"parameters", Json::array({Json{{"name", "gains.ki"}, {"value", ki}}})}});
  const std::optional<Json> set = next_op(fox, "parameterValues");
  ASSERT_TRUE(set);
  EXPECT_EQ((*set)["id"], "s2");
  EXPECT_EQ((*set)["parameters"][0]["value"].get<double>(), ki);
  EXPECT_EQ(app_->config()["gains"]["ki"].get<double>(), ki);
  const std::optional<Json> update = next_op(watcher, "parameterValues");
  ASSERT_TRUE(update);
  EXPECT_FALSE(update->contains("id"));
  ASSERT_EQ((*update)["parameters"].size(), 1u);
  EXPECT_EQ((*update)["parameters"][0]["name"], "gains.ki");
  EXPECT_EQ((*update)["parameters"][0]["value"].get<double>(), ki);
}

TEST_F(FoxgloveTest, APublishedTargetIsRefusedUnderSomeoneElsesLease) {
  start();
  WsClient holder;
  ASSERT_EQ(holder.connect(port_, std::string("/ws?token=") + kToken), 101u);
  ASSERT_TRUE(holder.read_type("hello"));
  holder.send(Json{{"type", "acquire"}, {"id", 1}});
  const std::optional<Json> lease = holder.read_type("lease");
  ASSERT_TRUE(lease);
  ASSERT_TRUE((*lease)["granted"].get<bool>());

  const control::Preset preset = *control::find_preset("fma-1");
  const control::Vec3 target = testing::model_tip(preset, 0.8, 0.4);
  const std::string payload = Json{{"x", target.x()}, {"y", target.y()}, {"z", target.z()}}.dump();
  const Json before = app_->state()["target_m"];
  const Json advertise{
      {"op", "advertise"},
      {"channels",
       Json::array({Json{
           {"id", 4}, {"topic", "/softarm/cmd/target"}, {"encoding", "json"}, {"schemaName", "foxglove.Point3"}}})}};
  Fox fox;
  open(fox);
  fox.ws.send(advertise);
  fox.ws.send_binary(client_message(4, payload));
  const std::optional<Json> status = next_op(fox, "status");
  ASSERT_TRUE(status);
  EXPECT_EQ((*status)["level"], 2);
  EXPECT_THAT((*status)["message"].get<std::string>(), StartsWith("lease_held: "));
  fox.ws.send(Json{{"op", "setParameters"},
                   {"id", "p"},
                   {"parameters", Json::array({Json{{"name", "rbfnn"}, {"value", "paper"}}})}});
  const std::optional<Json> refused = next_op(fox, "status");
  ASSERT_TRUE(refused);
  EXPECT_EQ((*refused)["id"], "p");
  EXPECT_THAT((*refused)["message"].get<std::string>(), StartsWith("lease_held: "));
  EXPECT_EQ(app_->state()["target_m"], before);

  // the holder's key (?lease=) lets a Foxglove connection control
  Fox keyed;
  open(keyed, "&lease=" + (*lease)["key"].get<std::string>());
  keyed.ws.send(advertise);
  keyed.ws.send_binary(client_message(4, payload));
  EXPECT_TRUE(eventually(
      [&] {
        const Json t = app_->state()["target_m"];
        return std::abs(t[0].get<double>() - target.x()) < 1e-12 && std::abs(t[2].get<double>() - target.z()) < 1e-12;
      },
      3000ms));
  // and an unreachable target's 422 comes back with the nearest point
  keyed.ws.send_binary(client_message(4, R"({"target_m":[5,5,5]})"));
  const std::optional<Json> unreachable = next_op(keyed, "status");
  ASSERT_TRUE(unreachable);
  EXPECT_THAT((*unreachable)["message"].get<std::string>(), StartsWith("unreachable: "));
  EXPECT_THAT((*unreachable)["message"].get<std::string>(), HasSubstr("nearest_m"));
}

}  // namespace
}  // namespace softarm::server
