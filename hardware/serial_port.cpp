#include "hardware/serial_port.hpp"

#include <poll.h>
#include <sys/eventfd.h>
#include <termios.h>
#include <unistd.h>

#include <boost/asio/error.hpp>
#include <cerrno>
#include <cstdint>

namespace softarm::hardware {
namespace {

using boost::system::error_code;
using Clock = std::chrono::steady_clock;

error_code errno_code() { return {errno, boost::system::system_category()}; }

}  // namespace

SerialPort::SerialPort() : port_(io_), interrupt_fd_(::eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK)) {}

SerialPort::~SerialPort() {
  close();
  if (interrupt_fd_ >= 0) ::close(interrupt_fd_);
}

void SerialPort::interrupt() noexcept {
  interrupted_.store(true, std::memory_order_release);
  const std::uint64_t one = 1;
  [[maybe_unused]] const auto n = ::write(interrupt_fd_, &one, sizeof one);
}

void SerialPort::clear_interrupt() noexcept {
  std::uint64_t count = 0;
  [[maybe_unused]] const auto n = ::read(interrupt_fd_, &count, sizeof count);
  interrupted_.store(false, std::memory_order_release);
}

error_code SerialPort::open(const std::string& path, unsigned baud) {
  close();
  error_code ec;
  // Asio opens O_NONBLOCK and puts the line in raw mode (no echo, no CR/LF translation), which
  // the '\r'-terminated protocol needs.
  port_.open(path, ec);
  if (ec) return ec;
  using base = boost::asio::serial_port_base;
  port_.set_option(base::character_size(8), ec);
  if (!ec) port_.set_option(base::parity(base::parity::none), ec);
  if (!ec) port_.set_option(base::stop_bits(base::stop_bits::one), ec);
  if (!ec) port_.set_option(base::flow_control(base::flow_control::none), ec);
  if (!ec) ec = set_baud(baud);
  if (ec) close();
  return ec;
}

void SerialPort::close() noexcept {
  error_code ignored;
  if (port_.is_open()) port_.close(ignored);
  pending_.clear();
  baud_ = 0;
}

bool SerialPort::is_open() const noexcept { return port_.is_open(); }

error_code SerialPort::set_baud(unsigned baud) {
  error_code ec;
  port_.set_option(boost::asio::serial_port_base::baud_rate(baud), ec);
  if (!ec) baud_ = baud;
  return ec;
}

error_code SerialPort::wait(short events, Clock::time_point deadline) {
  for (;;) {
    if (interrupted_.load(std::memory_order_acquire)) return boost::asio::error::operation_aborted;
    const auto left = std::chrono::ceil<std::chrono::milliseconds>(deadline - Clock::now());
    if (left.count() <= 0) return boost::asio::error::timed_out;
    pollfd fds[2] = {{port_.native_handle(), events, 0}, {interrupt_fd_, POLLIN, 0}};
    const int n = ::poll(fds, interrupt_fd_ >= 0 ? 2 : 1, static_cast<int>(left.count()));
    if (n < 0) {
      if (errno == EINTR) continue;
      return errno_code();
    }
    if (n == 0) continue;                   // the loop re-checks the deadline
    if (fds[1].revents & POLLIN) continue;  // the flag above says why
    const pollfd& fd = fds[0];
    if (fd.revents & POLLNVAL) return boost::asio::error::bad_descriptor;
    // POLLHUP / POLLERR: the read or write that follows reports the error itself.
    return {};
  }
}

error_code SerialPort::write_all(std::string_view data, std::chrono::milliseconds timeout) {
  if (!is_open()) return boost::asio::error::not_connected;
  const auto deadline = Clock::now() + timeout;
  while (!data.empty()) {
    if (const auto ec = wait(POLLOUT, deadline)) return ec;
    const ssize_t n = ::write(port_.native_handle(), data.data(), data.size());
    if (n < 0) {
      if (errno == EINTR || errno == EAGAIN) continue;
      return errno_code();
    }
    data.remove_prefix(static_cast<std::size_t>(n));
  }
  return {};
}

error_code SerialPort::read_line(std::string& line, std::chrono::milliseconds timeout) {
  if (!is_open()) return boost::asio::error::not_connected;
  const auto deadline = Clock::now() + timeout;
  for (;;) {
    if (const std::size_t cr = pending_.find('\r'); cr != std::string::npos) {
      line.assign(pending_, 0, cr);
      pending_.erase(0, cr + 1);
      return {};
    }
    if (pending_.size() > kMaxLine) {
      pending_.clear();
      return boost::asio::error::message_size;
    }
    if (const auto ec = wait(POLLIN, deadline)) return ec;
    char buf[512];
    const ssize_t n = ::read(port_.native_handle(), buf, sizeof buf);
    if (n < 0) {
      if (errno == EINTR || errno == EAGAIN) continue;
      return errno_code();  // a pseudo-terminal whose master closed gives EIO
    }
    if (n == 0) return boost::asio::error::eof;
    pending_.append(buf, static_cast<std::size_t>(n));
  }
}

void SerialPort::flush_input() noexcept {
  pending_.clear();
  if (is_open()) ::tcflush(port_.native_handle(), TCIFLUSH);
}

error_code SerialPort::send_break() {
  error_code ec;
  port_.send_break(ec);
  return ec;
}

}  // namespace softarm::hardware
