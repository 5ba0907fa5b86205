#include "hardware/igtl_emulator.hpp"

#include <arpa/inet.h>
#include <igtlMessageBase.h>
#include <igtlPositionMessage.h>
#include <igtlStatusMessage.h>
#include <igtlStringMessage.h>
#include <igtlTimeStamp.h>
#include <igtlTransformMessage.h>
#include <igtl_header.h>
#include <igtl_util.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cerrno>
#include <cstring>
#include <stdexcept>
#include <system_error>
#include <utility>

namespace softarm::hardware {
namespace {

constexpr int kUnknownBodyBytes = 5003;  // more than the tracker's 4096-byte skip buffer
constexpr int kTxByte = 9 * 4;           // TX, the 10th big-endian float of the TRANSFORM body
constexpr int kWaitSlice_ms = EmulatorLink::kWaitSlice_ms;

std::int64_t to_ns(SteadyClock::time_point t) noexcept { return EmulatorLink::ns(t); }

void put_big_endian(unsigned char* out, std::uint64_t value, int count) noexcept {
  for (int i = count - 1; i >= 0; --i) {
    out[i] = static_cast<unsigned char>(value & 0xFF);
    value >>= 8;
  }
}

void stamp(igtl::MessageBase& message) {
  igtl::TimeStamp::Pointer now = igtl::TimeStamp::New();
  now->GetTime();
  message.SetTimeStamp(now);
}

}  // namespace

IgtlEmulator::IgtlEmulator(IgtlEmulatorConfig config, IgtlPoseSource source)
    : config_(std::move(config)), source_(std::move(source)) {
  if (config_.tools.size() > static_cast<std::size_t>(kMaxTools)) {
    throw std::invalid_argument("igtl emulator: at most kMaxTools tools");
  }
  for (const std::string& name : config_.tools) {
    if (name.empty() || name.size() > IGTL_HEADER_NAME_SIZE) {
      throw std::invalid_argument("igtl emulator: names have 1 to 20 characters: '" + name + "'");
    }
  }
  if (config_.unknown_name.empty() || config_.unknown_name.size() > IGTL_HEADER_NAME_SIZE) {
    throw std::invalid_argument("igtl emulator: unknown_name has 1 to 20 characters");
  }
  if (!(config_.rate_hz > 0.0) || config_.keepalive.count() <= 0) {
    throw std::invalid_argument("igtl emulator: rate_hz and keepalive must be > 0");
  }
}

IgtlEmulator::~IgtlEmulator() { stop(); }

void IgtlEmulator::start() {
  if (thread_.joinable()) return;
  listen_fd_ = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (listen_fd_ < 0) throw std::runtime_error("igtl emulator: socket: " + std::system_category().message(errno));
  const int on = 1;
  ::setsockopt(listen_fd_, SOL_SOCKET, SO_REUSEADDR, &on, sizeof(on));
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  address.sin_port = 0;
  socklen_t length = sizeof(address);
  if (::bind(listen_fd_, reinterpret_cast<sockaddr*>(&address), sizeof(address)) != 0 || ::listen(listen_fd_, 4) != 0 ||
      ::getsockname(listen_fd_, reinterpret_cast<sockaddr*>(&address), &length) != 0) {
    const int error = errno;
    ::close(listen_fd_);
    listen_fd_ = -1;
    throw std::runtime_error("igtl emulator: listen on 127.0.0.1: " + std::system_category().message(error));
  }
  port_ = ntohs(address.sin_port);
  link_.clear_stop();
  start_time_ = SteadyClock::now();
  thread_ = std::thread([this] { run(); });
}

void IgtlEmulator::stop() noexcept {
  link_.request_stop();
  if (thread_.joinable()) thread_.join();
  close_client();
  if (listen_fd_ >= 0) ::close(listen_fd_);
  listen_fd_ = -1;
}

void IgtlEmulator::set_tool_missing(int tool, bool missing) noexcept {
  if (tool >= 0 && tool < kMaxTools) missing_[tool].store(missing);
}

SteadyClock::time_point IgtlEmulator::last_sent(int tool) const noexcept {
  if (tool < 0 || tool >= kMaxTools) return {};
  return SteadyClock::time_point(std::chrono::nanoseconds(last_sent_ns_[tool].load()));
}

void IgtlEmulator::close_client() noexcept {
  if (client_fd_ >= 0) ::close(client_fd_);
  client_fd_ = -1;
  link_.client_closed();
}

void IgtlEmulator::run() {
  const auto period =
      std::chrono::duration_cast<SteadyClock::duration>(std::chrono::duration<double>(1.0 / config_.rate_hz));
  auto next_tick = SteadyClock::now();
  while (!link_.stopping()) {
    if (client_fd_ < 0) {
      // Non-blocking, so a client that stops reading cannot block stop() in send().
      const int fd = link_.accept_client(
          listen_fd_, [this] { return ::accept4(listen_fd_, nullptr, nullptr, SOCK_NONBLOCK | SOCK_CLOEXEC); });
      if (fd < 0) continue;
      const int on = 1;
      ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &on, sizeof(on));
      client_fd_ = fd;
      next_tick = last_message_ = SteadyClock::now();
      continue;
    }
    if (link_.take_drop()) {
      close_client();
      continue;
    }
    // Wait for the tick watching the client: a tracker never sends, so readable means it left.
    const bool stalled = link_.stalled();
    const auto wait = stalled ? std::chrono::milliseconds(kWaitSlice_ms)
                              : std::chrono::ceil<std::chrono::milliseconds>(next_tick - SteadyClock::now());
    pollfd entry{client_fd_, POLLIN, 0};
    if (::poll(&entry, 1, static_cast<int>(std::clamp<std::int64_t>(wait.count(), 0, kWaitSlice_ms))) > 0) {
      char sink[256];
      const ssize_t n = ::recv(client_fd_, sink, sizeof(sink), MSG_DONTWAIT);
      if (n == 0 || (n < 0 && errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR)) {
        close_client();
        continue;
      }
    }
    const auto now = SteadyClock::now();
    if (link_.stalled(now)) {
      next_tick = last_message_ = now;
      continue;
    }
    if (now >= next_tick) {
      if (!send_tick(std::chrono::duration<double>(now - start_time_).count())) {
        close_client();
        continue;
      }
      next_tick += period;
      if (next_tick < now) next_tick = now + period;  // after a hiccup: no burst to catch up
    }
    if (now - last_message_ >= config_.keepalive && !send_status()) close_client();
  }
}

bool IgtlEmulator::send_all(const void* data, std::size_t size) {
  const auto* bytes = static_cast<const unsigned char*>(data);
  while (size > 0) {
    if (link_.stopping()) return false;
    const ssize_t n = ::send(client_fd_, bytes, size, MSG_NOSIGNAL);
    if (n > 0) {
      bytes += n;
      size -= static_cast<std::size_t>(n);
      continue;
    }
    if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR)) {
      pollfd entry{client_fd_, POLLOUT, 0};
      ::poll(&entry, 1, kWaitSlice_ms);
      continue;
    }
    return false;
  }
  last_message_ = SteadyClock::now();
  return true;
}

bool IgtlEmulator::send_tick(double t_s) {
  const bool unknown = unknown_.load();
  for (std::size_t i = 0; i < config_.tools.size(); ++i) {
    const int tool = static_cast<int>(i);
    if (!missing_[i].load()) {
      if (const std::optional<ToolPose> pose = source_ ? source_(tool, t_s) : std::nullopt) {
        int corrupt = corrupt_.load();
        while (corrupt > 0 && !corrupt_.compare_exchange_weak(corrupt, corrupt - 1)) {
        }
        if (!send_transform(config_.tools[i], *pose, corrupt > 0)) return false;
        if (corrupt > 0) {
          corrupted_.fetch_add(1);
        } else {
          transforms_.fetch_add(1);
          last_sent_ns_[i].store(to_ns(SteadyClock::now()));
        }
      }
    }
    if (unknown && i == 0 && !send_unknown()) return false;
  }
  return true;
}

bool IgtlEmulator::send_transform(const std::string& name, const ToolPose& pose, bool corrupt) {
  igtl::TransformMessage::Pointer message = igtl::TransformMessage::New();
  message->SetDeviceName(name.c_str());
  const Eigen::Matrix3d rotation = pose.rotation.normalized().toRotationMatrix();
  igtl::Matrix4x4 m;
  for (int row = 0; row < 3; ++row) {
    for (int col = 0; col < 3; ++col) m[row][col] = static_cast<float>(rotation(row, col));
    m[row][3] = static_cast<float>(pose.position_mm[row]);
    m[3][row] = 0.0f;
  }
  m[3][3] = 1.0f;
  message->SetMatrix(m);
  stamp(*message);
  message->Pack();
  auto* bytes = static_cast<unsigned char*>(message->GetPackPointer());
  // TX's sign and exponent byte: the pose turns to garbage and the header's CRC64 no longer
  // matches the body.
  if (corrupt) bytes[IGTL_HEADER_SIZE + kTxByte] ^= 0x40;
  return send_all(bytes, static_cast<std::size_t>(message->GetPackSize()));
}

bool IgtlEmulator::send_unknown() {
  igtl::StringMessage::Pointer text = igtl::StringMessage::New();
  text->SetDeviceName("Console");
  text->SetString("softarm emulator");
  stamp(*text);
  text->Pack();
  if (!send_all(text->GetPackPointer(), static_cast<std::size_t>(text->GetPackSize()))) return false;
  unknown_sent_.fetch_add(1);

  // A known tool's name with another type: the tracker must go by type, not by name alone.
  igtl::PositionMessage::Pointer position = igtl::PositionMessage::New();
  position->SetDeviceName(config_.tools.empty() ? "Stylus" : config_.tools.front().c_str());
  position->SetPosition(1.0f, 2.0f, 3.0f);
  position->SetQuaternion(0.0f, 0.0f, 0.0f, 1.0f);
  stamp(*position);
  position->Pack();
  if (!send_all(position->GetPackPointer(), static_cast<std::size_t>(position->GetPackSize()))) return false;
  unknown_sent_.fetch_add(1);

  ToolPose reference;
  reference.position_mm = Eigen::Vector3d(-100.0, 50.0, 400.0);
  if (!send_transform(config_.unknown_name, reference, false)) return false;
  unknown_sent_.fetch_add(1);

  // A type no library knows, built by hand from the header layout (HARDWARE.md): version 1,
  // type[12], device name[20], timestamp, body size, CRC64 of the body, big-endian.
  std::vector<unsigned char> message(IGTL_HEADER_SIZE + kUnknownBodyBytes, 0);
  unsigned char* body = message.data() + IGTL_HEADER_SIZE;
  for (int i = 0; i < kUnknownBodyBytes; ++i) body[i] = static_cast<unsigned char>(i * 7 + 3);
  put_big_endian(message.data(), 1, 2);
  std::memcpy(message.data() + 2, "SOFTARM_X", 9);
  std::memcpy(message.data() + 2 + IGTL_HEADER_TYPE_SIZE, "Emulator", 8);
  unsigned char* tail = message.data() + 2 + IGTL_HEADER_TYPE_SIZE + IGTL_HEADER_NAME_SIZE;
  put_big_endian(tail + 8, kUnknownBodyBytes, 8);
  put_big_endian(tail + 16, crc64(body, kUnknownBodyBytes, 0), 8);
  if (!send_all(message.data(), message.size())) return false;
  unknown_sent_.fetch_add(1);
  return true;
}

bool IgtlEmulator::send_status() {
  igtl::StatusMessage::Pointer status = igtl::StatusMessage::New();
  status->SetDeviceName("");
  status->SetCode(igtl::StatusMessage::STATUS_OK);
  status->SetSubCode(0);
  status->SetErrorName("");
  status->SetStatusString("");
  stamp(*status);
  status->Pack();
  if (!send_all(status->GetPackPointer(), static_cast<std::size_t>(status->GetPackSize()))) return false;
  status_.fetch_add(1);
  return true;
}

}  // namespace softarm::hardware
