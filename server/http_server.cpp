#include "server/http_server.hpp"

#include <boost/asio/ip/address.hpp>

#include <random>

#include "server/http_hub.hpp"

namespace softarm::server {

HttpServer::HttpServer(Api& api, Options options) : hub_(std::make_unique<Hub>(api, std::move(options))) {}

HttpServer::~HttpServer() { hub_->stop(); }

boost::asio::ip::tcp::endpoint HttpServer::start() { return hub_->start(); }

void HttpServer::stop() { hub_->stop(); }

HttpServerStats HttpServer::stats() const { return hub_->stats(); }

std::string HttpServer::metrics_text() const { return hub_->metrics_text(); }

std::string HttpServer::dashboard_url() const { return hub_->dashboard_url(); }

std::string generate_token() {
  std::random_device random;
  static constexpr char kHex[] = "0123456789abcdef";
  std::string token;
  for (int i = 0; i < 8; ++i) {
    const std::uint32_t word = random();
    for (int nibble = 0; nibble < 4; ++nibble) token += kHex[(word >> (4 * nibble)) & 0xF];
  }
  return token;
}

std::optional<std::pair<std::string, std::uint16_t>> parse_listen_address(std::string_view text) {
  std::string_view host;
  std::string_view port;
  if (text.starts_with("[")) {
    const std::size_t close = text.find(']');
    if (close == std::string_view::npos || close + 1 >= text.size() || text[close + 1] != ':') return std::nullopt;
    host = text.substr(1, close - 1);
    port = text.substr(close + 2);
  } else {
    const std::size_t colon = text.rfind(':');
    if (colon == std::string_view::npos) return std::nullopt;
    host = text.substr(0, colon);
    port = text.substr(colon + 1);
  }
  if (port.empty() || port.size() > 5) return std::nullopt;
  unsigned value = 0;
  for (const char c : port) {
    if (c < '0' || c > '9') return std::nullopt;
    value = value * 10 + static_cast<unsigned>(c - '0');
  }
  if (value > 65535) return std::nullopt;
  std::string address = host == "localhost" ? std::string("127.0.0.1") : std::string(host);
  boost::system::error_code ec;
  boost::asio::ip::make_address(address, ec);
  if (ec) return std::nullopt;
  return std::make_pair(std::move(address), static_cast<std::uint16_t>(value));
}

}  // namespace softarm::server
