// One client of the Foxglove WebSocket endpoint /foxglove (subprotocol foxglove.websocket.v1;
// README "Foxglove and MCAP", issue 12). Everything but offer_* and close runs on its strand.
//
// On connect: serverInfo, then the advertisement of the five channels of foxglove_channels.hpp.
// The Hub's 50 Hz tick hands every client the same payloads (built once per tick): a client gets
// those of the channels it subscribes to, framed with its subscription id, and a time message.
// state, tip, target, scene and time are newest-wins (one unsent message each at most); events,
// the workspace scene and parameter updates are kept in order up to ws_queue_limit; answers
// (status, parameterValues) leave in request order and bound the reading as on /ws (WsOutbox).
//
// Parameters and published targets go through the same Api calls as REST (put_gains,
// put_estimator, post_target) on the Hub's client lane, so the same checks apply; both are control
// requests, refused while someone else holds the lease unless the connection's ?lease= key is the
// holder's. Every refusal is a status message (level error) whose text starts with the API's
// error code ("lease_held: ...").
//
// Control requests of one client run one at a time, at most one per state period (50 Hz): a
// slider dragged in Foxglove, or a client pipelining sets, cannot flood the client lane, the
// loop's command ring or (each gains change is an event) the /ws clients' event queues. What
// waits counts against ws_reply_limit, so a client that sends faster is slowed down by TCP.
#pragma once

#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/beast/core/flat_buffer.hpp>
#include <boost/beast/core/tcp_stream.hpp>
#include <boost/beast/websocket/stream.hpp>

#include <array>
#include <chrono>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <string_view>
#include <vector>

#include "server/foxglove_channels.hpp"
#include "server/http_hub.hpp"
#include "server/ws_outbox.hpp"

namespace softarm::server {

inline constexpr std::string_view kFoxgloveSubprotocol = "foxglove.websocket.v1";

// One tick's payloads, shared by every Foxglove client.
struct FoxgloveTick {
  std::uint64_t stamp_ns = 0;
  // Per published channel (foxglove::ChannelIndex); events are not sent per tick (null), nor
  // the scene without a kinematic model.
  std::array<std::shared_ptr<const std::string>, foxglove::kChannelCount> payloads{};
};

// A parameter as the protocol carries it: {"name","value"}.
struct FoxgloveParameterUpdate {
  std::vector<Json> parameters;
};

// The parameter names (README): gains.kp .. gains.ki, estimator, rbfnn, anti_windup, shaping.
const std::vector<std::string>& foxglove_parameter_names();
// Their values from Api::config() (the names asked for; empty: all).
Json foxglove_parameters(const Json& config, const std::vector<std::string>& names);
// The parameters an event of kind "gains" or "estimator" changes, as {"name","value"} objects
// (empty for other events).
std::vector<Json> foxglove_parameters_of_event(const Json& event);

class FoxgloveSession : public std::enable_shared_from_this<FoxgloveSession> {
 public:
  // lease_key: the connection's ?lease= (empty: none).
  FoxgloveSession(Hub& hub, boost::asio::ip::tcp::socket&& socket, ConnectionSlot slot, std::string lease_key);
  ~FoxgloveSession();
  FoxgloveSession(const FoxgloveSession&) = delete;
  FoxgloveSession& operator=(const FoxgloveSession&) = delete;

  // The ws slot (Hub::try_open_ws) is taken and the request asked for the subprotocol.
  void run(const HttpRequest& req);
  // From any thread.
  void offer_tick(std::shared_ptr<const FoxgloveTick> tick);
  void offer_event(std::shared_ptr<const std::string> log_payload, std::uint64_t stamp_ns);
  void offer_parameters(std::shared_ptr<const FoxgloveParameterUpdate> update);
  void close();

 private:
  // Newest-wins slots of the outbox: the four per-tick channels and the time.
  static constexpr int kTimeSlot = foxglove::kChannelCount;

  void on_accept(boost::beast::error_code ec);
  void maybe_read();
  void on_read(boost::beast::error_code ec, std::size_t);
  void handle_text(std::string_view text);
  void handle_binary(std::string_view data);
  void subscribe(const Json& message);
  void unsubscribe(const Json& message);
  void client_advertise(const Json& message);
  void client_unadvertise(const Json& message);
  void get_parameters(const Json& message);
  void set_parameters(const Json& message);
  void subscribe_parameters(const Json& message, bool subscribe);
  void publish_target(std::string_view payload);
  void send_workspace(std::uint32_t subscription);
  // Control requests, paced: job runs (and posts its Api call to the lane) when its turn comes;
  // the lane's answer, back on the strand, calls control_done().
  void enqueue_control(std::function<void()> job);
  void pump_control();
  void control_done();

  // A status message (level 0 info, 1 warning, 2 error) as an answer in its place.
  void status(int level, const std::string& message, const Json& id = nullptr);
  void reply(const Json& message);
  void push_data(WsOutbox::Kind kind, int slot, std::uint32_t subscription, std::uint64_t stamp_ns,
                 std::shared_ptr<const std::string> payload);
  std::optional<std::uint32_t> subscription_of(int channel) const;
  // nullopt if this client may control; else the lease_held refusal's text.
  std::optional<std::string> lease_refusal() const;
  void finish(boost::beast::error_code ec, const char* what);

  Hub& hub_;
  boost::beast::websocket::stream<boost::beast::tcp_stream> ws_;
  ConnectionSlot slot_;
  const std::uint64_t id_;
  const std::string name_;
  const std::string lease_key_;
  boost::beast::flat_buffer buffer_;
  WsOutbox out_;
  bool accepted_ = false;
  bool reading_ = false;
  bool paused_ = false;
  bool closed_ = false;
  bool informed_ = false;                                 // serverInfo is queued: time messages may follow
  std::map<std::uint32_t, int> subscriptions_;            // subscription id -> channel
  std::map<std::uint32_t, std::string> client_channels_;  // advertised by the client: id -> topic
  std::set<std::string> parameter_subscriptions_;
  std::deque<std::function<void()>> control_waiting_;
  bool control_busy_ = false;
  bool control_timer_armed_ = false;
  std::chrono::steady_clock::time_point next_control_{};
  boost::asio::steady_timer control_timer_;
};

}  // namespace softarm::server
