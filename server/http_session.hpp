// One HTTP connection of the transport (server/http_server.hpp): read a request head (within
// http_head_timeout), check it, read its body, answer, read the next. Runs on its strand. The
// e-stop is answered right there; other Api calls run on the Hub's pools and sample exports on an
// export thread. A WebSocket upgrade hands the socket and the connection's slot to a WsSession.
#pragma once

#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core/flat_buffer.hpp>
#include <boost/beast/core/tcp_stream.hpp>
#include <boost/beast/http/empty_body.hpp>
#include <boost/beast/http/message.hpp>
#include <boost/beast/http/parser.hpp>
#include <boost/beast/http/serializer.hpp>
#include <boost/beast/http/string_body.hpp>

#include <array>
#include <cstdint>
#include <functional>
#include <future>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "server/http_hub.hpp"
#include "server/http_routes.hpp"

namespace softarm::server {

class HttpSession : public std::enable_shared_from_this<HttpSession> {
 public:
  HttpSession(Hub& hub, boost::asio::ip::tcp::socket&& socket);
  HttpSession(const HttpSession&) = delete;
  HttpSession& operator=(const HttpSession&) = delete;

  // Starts reading, holding slot until the connection ends.
  void run(ConnectionSlot slot);
  // From any thread: the connection limits evicted this connection (it was waiting for a
  // request head); close it.
  void evict();

  struct Reply {
    unsigned status = 200;
    std::string content_type = "application/json";
    std::string body;
    std::vector<std::pair<std::string, std::string>> headers;
    bool close = false;  // close the connection after it (the request was not fully read)
  };

 private:
  struct StreamPart {
    bool header = false;                // the response header comes first
    std::shared_ptr<std::string> data;  // one chunk
    bool last = false;                  // then the last chunk
    std::shared_ptr<std::promise<boost::beast::error_code>> done;
  };

  void do_read();
  void on_header(boost::beast::error_code ec, std::size_t);
  void on_read(boost::beast::error_code ec, std::size_t);
  void handle(HttpRequest req);
  void handle_ws(HttpRequest req, const std::string& path, const std::string& query);
  void handle_api(HttpRequest req, const std::string& path, const std::string& query);
  void handle_static(const HttpRequest& req, const std::string& path, const std::string& query);
  Reply method_not_allowed(const HttpRequest& req, const std::string& path, const std::string& allow);
  // Runs job (an Api call) on the work pool, then answers on this connection's strand.
  void run_job(std::function<Reply()> job);
  void send(Reply reply);
  template <class Message>
  void write(std::shared_ptr<Message> message);
  void on_write(bool close, boost::beast::error_code ec);
  void do_close();
  void do_drain();

  // Sample exports: chunked (HTTP/1.1) or until close (HTTP/1.0).
  void start_export(std::int64_t id, const char* format);
  void export_samples(std::int64_t id, const std::string& format);
  boost::beast::error_code wait(std::future<boost::beast::error_code>& future);
  std::future<boost::beast::error_code> post_stream_part(StreamPart part);
  void write_stream_part(StreamPart part);
  void on_export_done(bool ok);

  Hub& hub_;
  boost::beast::tcp_stream stream_;
  ConnectionSlot slot_;
  boost::beast::flat_buffer buffer_;
  std::optional<boost::beast::http::request_parser<boost::beast::http::string_body>> parser_;
  unsigned version_ = 11;
  bool keep_alive_ = true;
  bool head_ = false;
  bool closed_ = false;
  std::size_t drain_left_ = 0;
  std::array<char, 4096> drain_buffer_{};
  bool chunked_ = true;
  std::optional<boost::beast::http::response<boost::beast::http::empty_body>> export_response_;
  std::optional<boost::beast::http::response_serializer<boost::beast::http::empty_body>> export_serializer_;
};

}  // namespace softarm::server
