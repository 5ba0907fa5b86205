// A small serial line on Boost.Asio's serial_port: 8N1, no flow control, line reads that end at
// '\r' (the NDI Combined API's terminator) with a timeout. Blocking calls for one I/O thread;
// every wait is bounded (poll(2) on the native handle), so a silent or hung-up device never
// blocks the caller past its deadline, and interrupt() (the one call any thread may make) ends
// a wait at once. Otherwise not thread-safe; not real-time.
#pragma once

#include <boost/asio/io_context.hpp>
#include <boost/asio/serial_port.hpp>
#include <boost/system/error_code.hpp>

#include <atomic>
#include <chrono>
#include <cstddef>
#include <string>
#include <string_view>

namespace softarm::hardware {

class SerialPort {
 public:
  // A line longer than this without '\r' is dropped (read_line fails with message_size).
  static constexpr std::size_t kMaxLine = 4096;

  SerialPort();
  ~SerialPort();
  SerialPort(const SerialPort&) = delete;
  SerialPort& operator=(const SerialPort&) = delete;

  // Opens `path` (raw mode, as Asio configures it) at `baud` 8N1 without flow control.
  [[nodiscard]] boost::system::error_code open(const std::string& path, unsigned baud);
  void close() noexcept;
  bool is_open() const noexcept;

  // Changes the line rate; bytes still buffered by this object are kept.
  [[nodiscard]] boost::system::error_code set_baud(unsigned baud);
  unsigned baud() const noexcept { return baud_; }

  // Writes every byte or fails (timed_out if the line does not take them within `timeout`).
  [[nodiscard]] boost::system::error_code write_all(std::string_view data, std::chrono::milliseconds timeout);
  // The next line up to '\r' (the '\r' not included) into `line`. timed_out if no '\r' arrives
  // within `timeout` (the partial line stays buffered for the next call); eof / an I/O error if
  // the device hung up.
  [[nodiscard]] boost::system::error_code read_line(std::string& line, std::chrono::milliseconds timeout);
  // Drops everything received but not yet read (the kernel's queue and this object's buffer).
  void flush_input() noexcept;
  // A serial break (the NDI hardware reset). A pseudo-terminal cannot carry one: there this is a
  // no-op that succeeds.
  [[nodiscard]] boost::system::error_code send_break();

  // Thread-safe: the current wait and every later one fail at once with operation_aborted, until
  // clear_interrupt() (so an owner's stop() need not sit out a device's timeouts).
  void interrupt() noexcept;
  void clear_interrupt() noexcept;

 private:
  // Waits until the descriptor is readable (POLLIN) or writable (POLLOUT), or the deadline.
  boost::system::error_code wait(short events, std::chrono::steady_clock::time_point deadline);

  boost::asio::io_context io_;
  boost::asio::serial_port port_;
  std::string pending_;  // received bytes not yet returned as a line
  unsigned baud_ = 0;
  int interrupt_fd_ = -1;  // eventfd: readable while interrupted
  std::atomic<bool> interrupted_{false};
};

}  // namespace softarm::hardware
