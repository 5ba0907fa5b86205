// Load against a real `softarm serve` for the transport's fault tests and the e-stop benchmark:
// a long trial to plot, plot renders that keep the API's workers busy, idle sockets, a
// reconnecting slowloris, and e-stops timed over HTTP and over the WebSocket.
#pragma once

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "tests/server/serve_support.hpp"
#include "tests/server/ws_client.hpp"

namespace softarm::testing {

using Clock = std::chrono::steady_clock;

inline double ms_since(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

// `softarm simulate --db` of paper-sim for duration_s (1 kHz: 1000 samples a second): trial 1 of
// a fresh database, a completed trial long enough that a 4000 px plot reads every sample.
inline bool make_long_trial(const std::string& softarm, const std::filesystem::path& db, double duration_s,
                            const std::filesystem::path& log) {
  ChildProcess simulate({softarm, "simulate", "--preset", "paper-sim", "--duration", std::to_string(duration_s), "--db",
                         db.string(), "--quiet"},
                        log);
  const int status = simulate.wait();
  return WIFEXITED(status) && WEXITSTATUS(status) == 0;
}

// A loopback TCP connection, blocking, with a receive timeout.
class TcpConnection {
 public:
  explicit TcpConnection(int port) : fd_(::socket(AF_INET, SOCK_STREAM, 0)) {
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_port = htons(static_cast<std::uint16_t>(port));
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    connected_ = fd_ >= 0 && ::connect(fd_, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0;
  }
  ~TcpConnection() {
    if (fd_ >= 0) ::close(fd_);
  }
  TcpConnection(const TcpConnection&) = delete;
  TcpConnection& operator=(const TcpConnection&) = delete;

  bool connected() const { return connected_; }
  bool send(const std::string& text) {
    return ::send(fd_, text.data(), text.size(), MSG_NOSIGNAL) == static_cast<ssize_t>(text.size());
  }
  // True once the server has closed it (read returns 0 or an error); waits up to timeout.
  bool closed_by_peer(std::chrono::milliseconds timeout) {
    timeval tv{static_cast<time_t>(timeout.count() / 1000), static_cast<suseconds_t>((timeout.count() % 1000) * 1000)};
    setsockopt(fd_, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    char buffer[4096];
    for (;;) {
      const ssize_t n = ::recv(fd_, buffer, sizeof buffer, 0);
      if (n > 0) continue;
      return n == 0 || (errno != EAGAIN && errno != EWOULDBLOCK);
    }
  }

 private:
  int fd_;
  bool connected_ = false;
};

// Threads that each request a large figure of trial `id`, again and again until stopped:
// CPU-bound work on the API's workers.
class PlotRenders {
 public:
  PlotRenders(int port, int threads, std::int64_t id = 1) {
    for (int i = 0; i < threads; ++i) {
      threads_.emplace_back([this, port, id] {
        while (!stop_) {
          in_flight_.fetch_add(1);
          const HttpResponse r =
              http(port, "GET", "/api/trials/" + std::to_string(id) + "/plot.png?width=4000&height=1000");
          in_flight_.fetch_sub(1);
          (r.status == 200 ? done_ : failed_).fetch_add(1);
          if (!first_done_.load()) first_done_.store(true);
        }
      });
    }
  }
  ~PlotRenders() { stop(); }
  void stop() {
    stop_ = true;
    for (auto& t : threads_) t.join();
    threads_.clear();
  }
  int in_flight() const { return in_flight_.load(); }
  bool first_done() const { return first_done_.load(); }
  int done() const { return done_.load(); }
  int failed() const { return failed_.load(); }

 private:
  std::atomic<bool> stop_{false};
  std::atomic<int> in_flight_{0};
  std::atomic<bool> first_done_{false};
  std::atomic<int> done_{0};
  std::atomic<int> failed_{0};
  std::vector<std::thread> threads_;
};

// Sockets that connect and say nothing.
class IdleSockets {
 public:
  IdleSockets(int port, int count) {
    for (int i = 0; i < count; ++i) sockets_.push_back(std::make_unique<TcpConnection>(port));
  }
  int connected() const {
    return static_cast<int>(
        std::count_if(sockets_.begin(), sockets_.end(), [](const auto& s) { return s->connected(); }));
  }
  // How many the server has closed (each waited for up to per_socket).
  int closed_by_server(std::chrono::milliseconds per_socket) {
    int closed = 0;
    for (auto& s : sockets_) closed += s->connected() && s->closed_by_peer(per_socket);
    return closed;
  }

 private:
  std::vector<std::unique_ptr<TcpConnection>> sockets_;
};

// Each thread sends a request head a header line at a time, every `every`, never finishing it,
// and reconnects at once whenever the server closes the socket.
class Slowloris {
 public:
  Slowloris(int port, int threads, std::chrono::milliseconds every) {
    for (int i = 0; i < threads; ++i) {
      threads_.emplace_back([this, port, every] {
        while (!stop_) {
          TcpConnection c(port);
          connections_.fetch_add(1);
          if (!c.connected() || !c.send("GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\n")) {
            std::this_thread::sleep_for(std::chrono::milliseconds(5));
            continue;
          }
          for (int line = 0; !stop_; ++line) {
            if (c.closed_by_peer(every)) break;
            if (!c.send("X-Slow-" + std::to_string(line) + ": a\r\n")) break;
          }
        }
      });
    }
  }
  ~Slowloris() { stop(); }
  void stop() {
    stop_ = true;
    for (auto& t : threads_) t.join();
    threads_.clear();
  }
  int connections() const { return connections_.load(); }

 private:
  std::atomic<bool> stop_{false};
  std::atomic<int> connections_{0};
  std::vector<std::thread> threads_;
};

struct TimedEstop {
  bool ok = false;
  double ms = 0.0;  // connect (HTTP) or send (WebSocket) to the whole answer
};

// POST /api/estop on a new connection, as the dashboard's fallback or a script does.
inline TimedEstop http_estop(int port) {
  const auto start = Clock::now();
  const HttpResponse r = http(port, "POST", "/api/estop");
  return {r.status == 200 && r.body.find("\"estop\"") != std::string::npos, ms_since(start)};
}

// The WebSocket "estop" message on an open connection (what the dashboard sends first).
class WsEstop {
 public:
  explicit WsEstop(int port) {
    ok_ = ws_.connect(static_cast<std::uint16_t>(port), std::string("/ws?token=") + kServeToken) == 101 &&
          ws_.read_type("hello", std::chrono::seconds(10)).has_value();
  }
  bool connected() const { return ok_; }
  TimedEstop estop() {
    if (!ok_) return {};
    const std::string id = "estop-" + std::to_string(++count_);
    const auto start = Clock::now();
    ws_.send(server::Json{{"type", "estop"}, {"id", id}});
    // States and events may come first; the ack is the one with our id.
    while (ms_since(start) < 10000.0) {
      const std::optional<server::Json> m = ws_.read(std::chrono::milliseconds(10000));
      if (!m) break;
      // (operator[] of a const json asserts the key exists: states have no id)
      if (m->contains("id") && m->at("id") == id) return {m->at("type") == "ack", ms_since(start)};
    }
    ok_ = false;
    return {false, ms_since(start)};
  }

 private:
  WsClient ws_;
  bool ok_ = false;
  int count_ = 0;
};

inline double percentile(std::vector<double> values, double p) {
  if (values.empty()) return std::nan("");
  std::sort(values.begin(), values.end());
  return values[static_cast<std::size_t>(std::lround(p * static_cast<double>(values.size() - 1)))];
}

}  // namespace softarm::testing
