// What the TCP device emulators (IgtlEmulator, ModbusEmulator) share: one client at a time on a
// loopback listener, the stop flag their thread polls, the drop and stall faults tests inject,
// and the connection counters. Thread-safe; the accept and the drop check run on the emulator's
// thread.
#pragma once

#include <poll.h>

#include <atomic>
#include <chrono>
#include <cstdint>

#include "hardware/drivers.hpp"

namespace softarm::hardware {

class EmulatorLink {
 public:
  // The longest an emulator thread waits before it looks at its flags again.
  static constexpr int kWaitSlice_ms = 10;

  void clear_stop() noexcept { stop_.store(false); }
  void request_stop() noexcept { stop_.store(true); }
  bool stopping() const noexcept { return stop_.load(); }

  // Fault injection: close the current client (the next one is accepted), or stay silent.
  void drop_connection() noexcept { drop_.store(true); }
  void stall_for(std::chrono::milliseconds duration) noexcept {
    stall_until_ns_.store(ns(SteadyClock::now() + duration));
  }
  bool stalled(SteadyClock::time_point now = SteadyClock::now()) const noexcept {
    return ns(now) < stall_until_ns_.load();
  }

  std::uint64_t connections() const noexcept { return connections_.load(); }  // monotonic
  bool connected() const noexcept { return client_open_.load(); }

  // Emulator thread, no client: waits up to one slice for a connection on listen_fd and takes it
  // with accept() (the protocol's own: accept4, modbus_tcp_accept), which returns the client's
  // descriptor or -1. Returns that descriptor.
  template <typename Accept>
  int accept_client(int listen_fd, Accept&& accept) {
    pollfd entry{listen_fd, POLLIN, 0};
    if (::poll(&entry, 1, kWaitSlice_ms) <= 0) return -1;
    const int fd = accept();
    if (fd < 0) return -1;
    client_open_.store(true);
    drop_.store(false);  // a drop asked for before this client came is not this client's
    connections_.fetch_add(1);
    return fd;
  }
  // Emulator thread: true once per drop_connection(); the caller closes the client.
  bool take_drop() noexcept { return drop_.exchange(false); }
  void client_closed() noexcept { client_open_.store(false); }

  static std::int64_t ns(SteadyClock::time_point t) noexcept {
    return std::chrono::duration_cast<std::chrono::nanoseconds>(t.time_since_epoch()).count();
  }

 private:
  std::atomic<bool> stop_{false};
  std::atomic<bool> drop_{false};
  std::atomic<std::int64_t> stall_until_ns_{0};
  std::atomic<std::uint64_t> connections_{0};
  std::atomic<bool> client_open_{false};
};

}  // namespace softarm::hardware
