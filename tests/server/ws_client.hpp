// A blocking WebSocket test client on loopback (Beast), shared by the server tests.
#pragma once

#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/websocket.hpp>

#include <algorithm>
#include <chrono>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "server/api.hpp"

namespace softarm::testing {

using Headers = std::vector<std::pair<std::string, std::string>>;

class WsClient {
  using Json = server::Json;
  using tcp = boost::asio::ip::tcp;
 public:
  explicit WsClient(int receive_buffer_bytes = 0) : receive_buffer_bytes_(receive_buffer_bytes) {}

  // The status of the handshake's answer: 101 when the upgrade succeeded.
  unsigned connect(std::uint16_t port, const std::string& target, const Headers& headers = {}) {
    tcp::socket& socket = boost::beast::get_lowest_layer(ws_).socket();
    socket.open(tcp::v4());
    if (receive_buffer_bytes_ > 0) socket.set_option(boost::asio::socket_base::receive_buffer_size(receive_buffer_bytes_));
    socket.connect({boost::asio::ip::make_address("127.0.0.1"), port});
    ws_.set_option(boost::beast::websocket::stream_base::decorator([headers](boost::beast::websocket::request_type& req) {
      for (const auto& [name, value] : headers) req.set(name, value);
    }));
    boost::beast::websocket::response_type res;
    boost::beast::error_code ec;
    ws_.handshake(res, "127.0.0.1:" + std::to_string(port), target, ec);
    return res.result_int();
  }

  void send(const Json& message) {
    ws_.text(true);
    ws_.write(boost::asio::buffer(message.dump()));
  }

  // The next message, or nullopt if none within timeout (the connection is then closed) or the
  // server closed it.
  std::optional<Json> read(std::chrono::milliseconds timeout = std::chrono::milliseconds(3000)) {
    boost::beast::flat_buffer buffer;
    std::optional<boost::beast::error_code> result;
    boost::beast::get_lowest_layer(ws_).expires_after(timeout);
    ws_.async_read(buffer, [&](boost::beast::error_code ec, std::size_t) { result = ec; });
    ioc_.restart();
    ioc_.run();
    if (!result || *result) return std::nullopt;
    return Json::parse(boost::beast::buffers_to_string(buffer.data()));
  }

  // Reads past other messages (states, ...) until one of the given type arrives.
  std::optional<Json> read_type(const std::string& type, std::chrono::milliseconds timeout = std::chrono::milliseconds(3000)) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
      std::optional<Json> message = read(std::max(left, std::chrono::milliseconds(1)));
      if (!message) return std::nullopt;
      if ((*message)["type"] == type) return message;
    }
    return std::nullopt;
  }

  void close() {
    boost::beast::error_code ignored;
    boost::beast::get_lowest_layer(ws_).socket().shutdown(tcp::socket::shutdown_both, ignored);
    boost::beast::get_lowest_layer(ws_).close();
  }

 private:
  int receive_buffer_bytes_;
  boost::asio::io_context ioc_;
  boost::beast::websocket::stream<boost::beast::tcp_stream> ws_{ioc_};
};

}  // namespace softarm::testing
