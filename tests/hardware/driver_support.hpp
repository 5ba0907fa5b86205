// What the driver-against-emulator tests share: waiting for a condition with a deadline (never
// a bare sleep as the proof), the DeviceError a failing start() throws, a loopback port nobody
// listens on, and one whose accept queue is full.
#pragma once

#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <chrono>
#include <string>
#include <thread>

#include "hardware/drivers.hpp"

namespace softarm::testing {

// Polls `condition` every millisecond until it holds or `timeout` passes.
template <typename Condition>
bool wait_until(Condition condition, std::chrono::milliseconds timeout = std::chrono::milliseconds(2000)) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < deadline) {
    if (condition()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  return condition();
}

// The message of the DeviceError `driver.start()` throws; "" and a test failure if it returns.
template <typename Driver>
std::string start_error(Driver& driver) {
  try {
    driver.start();
  } catch (const hardware::DeviceError& error) {
    return error.what();
  }
  ADD_FAILURE() << "start() returned";
  return "";
}

// A TCP socket bound to 127.0.0.1 on a port the kernel chose (-1 if that failed); `port` is set.
inline int bound_loopback_socket(int& port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  socklen_t length = sizeof(address);
  if (fd < 0 || ::bind(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address)) != 0 ||
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&address), &length) != 0) {
    if (fd >= 0) ::close(fd);
    port = 0;
    return -1;
  }
  port = ntohs(address.sin_port);
  return fd;
}

// A port on 127.0.0.1 nobody listens on (bound, read, closed).
inline int closed_port() {
  int port = 0;
  const int fd = bound_loopback_socket(port);
  if (fd >= 0) ::close(fd);
  return port;
}

// A listener on 127.0.0.1 whose accept queue is full (backlog 0, one connection queued and never
// accepted): Linux drops further SYNs, so a connect() neither succeeds nor fails until the client
// gives up. ok() is false if any step failed.
class FullBacklogListener {
 public:
  FullBacklogListener() {
    listener_ = bound_loopback_socket(port_);
    if (listener_ < 0 || ::listen(listener_, 0) != 0) return;
    sockaddr_in address{};
    address.sin_family = AF_INET;
    address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    address.sin_port = htons(static_cast<std::uint16_t>(port_));
    queued_ = ::socket(AF_INET, SOCK_STREAM, 0);
    ok_ = queued_ >= 0 && ::connect(queued_, reinterpret_cast<sockaddr*>(&address), sizeof(address)) == 0;
  }
  ~FullBacklogListener() {
    if (queued_ >= 0) ::close(queued_);
    if (listener_ >= 0) ::close(listener_);
  }
  FullBacklogListener(const FullBacklogListener&) = delete;
  FullBacklogListener& operator=(const FullBacklogListener&) = delete;

  bool ok() const noexcept { return ok_; }
  int port() const noexcept { return port_; }

 private:
  int listener_ = -1;
  int queued_ = -1;
  int port_ = 0;
  bool ok_ = false;
};

}  // namespace softarm::testing
