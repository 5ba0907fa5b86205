#include "tests/server/ws_client.hpp"

#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/websocket.hpp>

#include <algorithm>

namespace softarm::testing {

namespace beast = boost::beast;
using tcp = boost::asio::ip::tcp;

struct WsClient::Impl {
  explicit Impl(int receive_buffer) : receive_buffer_bytes(receive_buffer) {}
  int receive_buffer_bytes;
  boost::asio::io_context ioc;
  beast::websocket::stream<beast::tcp_stream> ws{ioc};
  beast::websocket::response_type response;
};

WsClient::WsClient(int receive_buffer_bytes) : impl_(std::make_unique<Impl>(receive_buffer_bytes)) {}

WsClient::~WsClient() = default;

unsigned WsClient::connect(std::uint16_t port, const std::string& target, const Headers& headers) {
  tcp::socket& socket = beast::get_lowest_layer(impl_->ws).socket();
  socket.open(tcp::v4());
  if (impl_->receive_buffer_bytes > 0)
    socket.set_option(boost::asio::socket_base::receive_buffer_size(impl_->receive_buffer_bytes));
  socket.connect({boost::asio::ip::make_address("127.0.0.1"), port});
  impl_->ws.set_option(beast::websocket::stream_base::decorator([headers](beast::websocket::request_type& req) {
    for (const auto& [name, value] : headers) req.set(name, value);
  }));
  beast::error_code ec;
  impl_->ws.handshake(impl_->response, "127.0.0.1:" + std::to_string(port), target, ec);
  return impl_->response.result_int();
}

std::string WsClient::response_header(const std::string& name) const {
  const auto found = impl_->response.find(name);
  return found == impl_->response.end() ? std::string() : std::string(found->value());
}

const std::string& WsClient::response_body() const { return impl_->response.body(); }

void WsClient::send_text(const std::string& text) {
  impl_->ws.text(true);
  impl_->ws.write(boost::asio::buffer(text));
}

void WsClient::send_binary(const std::string& data) {
  impl_->ws.binary(true);
  impl_->ws.write(boost::asio::buffer(data));
}

std::optional<WsClient::Frame> WsClient::read_frame(std::chrono::milliseconds timeout) {
  beast::flat_buffer buffer;
  std::optional<beast::error_code> result;
  beast::get_lowest_layer(impl_->ws).expires_after(timeout);
  impl_->ws.async_read(buffer, [&](beast::error_code ec, std::size_t) { result = ec; });
  impl_->ioc.restart();
  impl_->ioc.run();
  if (!result || *result) return std::nullopt;
  return Frame{impl_->ws.got_binary(), beast::buffers_to_string(buffer.data())};
}

void WsClient::send(const Json& message) {
  impl_->ws.text(true);
  impl_->ws.write(boost::asio::buffer(message.dump()));
}

std::optional<server::Json> WsClient::read(std::chrono::milliseconds timeout) {
  std::optional<Frame> frame = read_frame(timeout);
  if (!frame) return std::nullopt;
  return Json::parse(frame->data);
}

std::optional<server::Json> WsClient::read_type(const std::string& type, std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < deadline) {
    const auto left =
        std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
    std::optional<Json> message = read(std::max(left, std::chrono::milliseconds(1)));
    if (!message) return std::nullopt;
    if ((*message)["type"] == type) return message;
  }
  return std::nullopt;
}

void WsClient::close() {
  beast::error_code ignored;
  beast::get_lowest_layer(impl_->ws).socket().shutdown(tcp::socket::shutdown_both, ignored);
  beast::get_lowest_layer(impl_->ws).close();
}

}  // namespace softarm::testing
