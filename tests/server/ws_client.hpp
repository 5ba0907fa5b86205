// A blocking WebSocket test client on loopback (Beast), shared by the server tests. Beast lives
// only in ws_client.cpp (library softarm_test_support), compiled once rather than in every test.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "server/api.hpp"

namespace softarm::testing {

using Headers = std::vector<std::pair<std::string, std::string>>;

class WsClient {
  using Json = server::Json;

 public:
  explicit WsClient(int receive_buffer_bytes = 0);
  ~WsClient();
  WsClient(const WsClient&) = delete;
  WsClient& operator=(const WsClient&) = delete;

  // The status of the handshake's answer: 101 when the upgrade succeeded.
  unsigned connect(std::uint16_t port, const std::string& target, const Headers& headers = {});

  // The handshake's answer: a header (empty if absent) and the body of a refusal.
  std::string response_header(const std::string& name) const;
  const std::string& response_body() const;

  void send(const Json& message);
  void send_text(const std::string& text);
  void send_binary(const std::string& data);

  struct Frame {
    bool binary = false;
    std::string data;
  };
  // The next message as it came (text or binary), or nullopt as read() says.
  std::optional<Frame> read_frame(std::chrono::milliseconds timeout = std::chrono::milliseconds(3000));

  // The next message, or nullopt if none within timeout (the connection is then closed) or the
  // server closed it.
  std::optional<Json> read(std::chrono::milliseconds timeout = std::chrono::milliseconds(3000));

  // Reads past other messages (states, ...) until one of the given type arrives.
  std::optional<Json> read_type(const std::string& type,
                                std::chrono::milliseconds timeout = std::chrono::milliseconds(3000));

  void close();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace softarm::testing
