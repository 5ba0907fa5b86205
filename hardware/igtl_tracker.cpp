#include "hardware/igtl_tracker.hpp"

#include <fcntl.h>
#include <igtlClientSocket.h>
#include <igtlMessageHeader.h>
#include <igtlTransformMessage.h>
#include <igtl_header.h>
#include <igtl_transform.h>
#include <netdb.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cerrno>
#include <cmath>
#include <set>
#include <string_view>
#include <system_error>
#include <utility>

namespace softarm::hardware {
namespace {

// Header layout (HARDWARE.md): version u16, type[12], device name[20], timestamp u64,
// body size u64, CRC64 u64, all big-endian.
constexpr std::size_t kBodySizeOffset = 2 + IGTL_HEADER_TYPE_SIZE + IGTL_HEADER_NAME_SIZE + 8;

std::uint64_t big_endian(const unsigned char* bytes, int count) noexcept {
  std::uint64_t value = 0;
  for (int i = 0; i < count; ++i) value = (value << 8) | bytes[i];
  return value;
}

std::string errno_text(int error) { return std::system_category().message(error); }

// igtl 1.11's ConnectToServer() is a blocking connect(): towards a host that does not answer it
// waits out the kernel's SYN retries (minutes), so neither connect_timeout nor stop() could bound
// it. This subclass connects non-blocking with a deadline and hands the descriptor to the socket,
// which then does the receiving as usual.
class TimedClientSocket : public igtl::ClientSocket {
 public:
  typedef TimedClientSocket Self;
  typedef igtl::ClientSocket Superclass;
  typedef igtl::SmartPointer<Self> Pointer;
  typedef igtl::SmartPointer<const Self> ConstPointer;
  igtlTypeMacro(TimedClientSocket, igtl::ClientSocket) igtlNewMacro(TimedClientSocket)

      // "" once connected, else why not. Gives up after `timeout`, or when `stop` turns true
      // (looked at every `slice`).
      std::string connect_within(const std::string& host, int port, std::chrono::milliseconds timeout,
                                 std::chrono::milliseconds slice, const std::atomic<bool>& stop) {
    const auto deadline = SteadyClock::now() + timeout;
    addrinfo hints{};
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    addrinfo* found = nullptr;
    const std::string service = std::to_string(port);
    if (const int rc = ::getaddrinfo(host.c_str(), service.c_str(), &hints, &found); rc != 0) {
      return std::string("cannot resolve host: ") + ::gai_strerror(rc);
    }
    std::string error = "no address";
    for (const addrinfo* ai = found; ai != nullptr; ai = ai->ai_next) {
      const int fd = ::socket(ai->ai_family, ai->ai_socktype | SOCK_NONBLOCK | SOCK_CLOEXEC, ai->ai_protocol);
      if (fd < 0) {
        error = errno_text(errno);
        continue;
      }
      int result = ::connect(fd, ai->ai_addr, ai->ai_addrlen) == 0 ? 0 : errno;
      if (result == EINPROGRESS) result = wait_connected(fd, deadline, slice, stop);
      if (result == 0) {
        // Back to blocking: the receive timeout (SO_RCVTIMEO) paces the reads from here on.
        ::fcntl(fd, F_SETFL, ::fcntl(fd, F_GETFL) & ~O_NONBLOCK);
        ::freeaddrinfo(found);
        this->m_SocketDescriptor = fd;
        return {};
      }
      ::close(fd);
      error = result == ETIMEDOUT   ? "timed out after " + std::to_string(timeout.count()) + " ms"
              : result == ECANCELED ? "stopped"
                                    : errno_text(result);
      if (result == ETIMEDOUT || result == ECANCELED) break;
    }
    ::freeaddrinfo(found);
    return error;
  }

  // igtl 1.11's CloseSocket() (its destructor's too) only shuts the socket down and forgets the
  // descriptor, never close(2)s it: every connection would leak one, and a server whose PLUS
  // link drops now and then would run out of descriptors. This closes it.
  void close_socket() noexcept {
    const int fd = this->m_SocketDescriptor;
    this->CloseSocket();
    if (fd >= 0) ::close(fd);
  }

 protected:
  TimedClientSocket() = default;
  ~TimedClientSocket() override { close_socket(); }

 private:
  static int wait_connected(int fd, SteadyClock::time_point deadline, std::chrono::milliseconds slice,
                            const std::atomic<bool>& stop) {
    for (;;) {
      if (stop.load(std::memory_order_acquire)) return ECANCELED;
      const auto left = std::chrono::ceil<std::chrono::milliseconds>(deadline - SteadyClock::now());
      if (left.count() <= 0) return ETIMEDOUT;
      pollfd entry{fd, POLLOUT, 0};
      const int rc = ::poll(&entry, 1, static_cast<int>(std::min(left, slice).count()));
      if (rc < 0 && errno != EINTR) return errno;
      if (rc > 0) {
        int error = 0;
        socklen_t length = sizeof(error);
        if (::getsockopt(fd, SOL_SOCKET, SO_ERROR, &error, &length) != 0) return errno;
        return error;
      }
    }
  }
};

}  // namespace

class IgtlTracker::Link {
 public:
  Link() : socket_(TimedClientSocket::New()) {}
  ~Link() { socket_->close_socket(); }
  Link(const Link&) = delete;
  Link& operator=(const Link&) = delete;

  std::string connect(const IgtlConfig& config, const std::atomic<bool>& stop) {
    std::string failure = socket_->connect_within(config.host, config.port, config.connect_timeout, config.poll, stop);
    if (!failure.empty()) return failure;
    socket_->SetReceiveTimeout(static_cast<int>(config.poll.count()));
    last_byte = SteadyClock::now();
    return {};
  }
  igtl::Socket& socket() noexcept { return *socket_; }

  SteadyClock::time_point last_byte{};        // for idle_timeout
  std::array<unsigned char, 4096> scratch{};  // bodies being skipped land here
  std::string error;                          // why the link ended

 private:
  TimedClientSocket::Pointer socket_;
};

IgtlTracker::IgtlTracker(IgtlConfig config) : config_(std::move(config)) {
  const auto fail = [](const std::string& what) { throw DeviceError("igtl: " + what); };
  if (config_.tools.empty() || config_.tools.size() > static_cast<std::size_t>(kMaxTools)) {
    fail("configure 1 to " + std::to_string(kMaxTools) + " transform names");
  }
  std::set<std::string> names;
  for (const std::string& tool : config_.tools) {
    if (tool.empty() || tool.size() > IGTL_HEADER_NAME_SIZE) {
      fail("transform name '" + tool + "' must have 1 to 20 characters (the header's device name)");
    }
    if (!names.insert(tool).second) fail("transform name '" + tool + "' is configured twice");
  }
  if (config_.port < 1 || config_.port > 65535) fail("port must be 1..65535");
  using std::chrono::milliseconds;
  if (config_.staleness <= milliseconds(0) || config_.connect_timeout <= milliseconds(0) ||
      config_.idle_timeout <= milliseconds(0) || config_.poll <= milliseconds(0) ||
      !Backoff::valid(config_.backoff_min, config_.backoff_max)) {
    fail("timeouts must be > 0 and backoff_max >= backoff_min");
  }
  if (config_.max_body_bytes < IGTL_TRANSFORM_SIZE) fail("max_body_bytes must hold a TRANSFORM");
  tools_ = static_cast<int>(config_.tools.size());
}

IgtlTracker::~IgtlTracker() { stop(); }

std::string IgtlTracker::endpoint() const { return config_.host + ":" + std::to_string(config_.port); }

void IgtlTracker::start() {
  if (thread_.joinable()) return;
  stop_.reset();
  auto link = std::make_unique<Link>();
  const std::string error = link->connect(config_, stop_.flag());
  if (!error.empty()) {
    const std::string text = "igtl " + endpoint() + ": connect failed: " + error;
    set_error(text);
    throw DeviceError(text);
  }
  set_health(DeviceHealth::kOk);
  thread_ = std::thread([this, first = std::move(link)]() mutable { run(std::move(first)); });
}

void IgtlTracker::stop() noexcept {
  stop_.request();
  if (thread_.joinable()) thread_.join();
  set_health(DeviceHealth::kStopped);
}

bool IgtlTracker::latest(TrackerFrame& out) noexcept {
  const Slot& slot = frames_.read();
  if (slot.frame.sequence == 0) return false;
  out = slot.frame;
  const auto now = SteadyClock::now();
  for (int i = 0; i < out.tools; ++i) {
    if (out.tool[i].status == ToolStatus::kOk && now - slot.seen[i] >= config_.staleness) {
      out.tool[i].status = ToolStatus::kMissing;
    }
  }
  return true;
}

void IgtlTracker::run(std::unique_ptr<Link> link) {
  Backoff backoff(config_.backoff_min, config_.backoff_max);
  while (!stop_.requested()) {
    if (!link) {
      if (!stop_.sleep_for(backoff.next())) break;
      auto next = std::make_unique<Link>();
      const std::string error = next->connect(config_, stop_.flag());
      if (!error.empty()) {
        set_error("igtl " + endpoint() + ": reconnect failed: " + error);
        continue;
      }
      link = std::move(next);
      backoff.reset();
      counters_.reconnects.fetch_add(1, std::memory_order_relaxed);
      set_health(DeviceHealth::kOk);
      continue;
    }
    const Outcome outcome = read_message(*link);
    if (outcome == Outcome::kOk) continue;
    if (outcome == Outcome::kStopped) break;
    if (outcome == Outcome::kIdle) {
      counters_.timeouts.fetch_add(1, std::memory_order_relaxed);
      link->error = "no data for " + std::to_string(config_.idle_timeout.count()) + " ms";
    }
    set_error("igtl " + endpoint() + ": " + link->error + "; reconnecting");
    set_health(DeviceHealth::kRecovering);
    link.reset();
  }
}

IgtlTracker::Outcome IgtlTracker::read_exact(Link& link, void* data, std::size_t size) {
  auto* bytes = static_cast<unsigned char*>(data);
  std::size_t got = 0;
  while (got < size) {
    if (stop_.requested()) return Outcome::kStopped;
    // readFully = 0: with readFully = 1, a receive timeout in the middle of a message makes
    // Socket::Receive return -1 and lose the bytes it already had, so a slow server would put
    // the stream out of step. One recv() per call keeps every byte.
    const int chunk = static_cast<int>(std::min<std::size_t>(size - got, 1u << 20));
    errno = 0;
    const int n = link.socket().Receive(bytes + got, chunk, 0);
    const int error = errno;
    if (n > 0) {
      got += static_cast<std::size_t>(n);
      link.last_byte = SteadyClock::now();
      continue;
    }
    // 1.11 returns -1 for every recv() error once a receive timeout is set; errno tells a
    // timeout (EAGAIN) from a reset connection.
    if (n < 0 && (error == EAGAIN || error == EWOULDBLOCK || error == EINTR)) {
      if (SteadyClock::now() - link.last_byte >= config_.idle_timeout) return Outcome::kIdle;
      continue;
    }
    link.error = n == 0 ? "connection closed by the server" : "receive failed: " + errno_text(error);
    return Outcome::kClosed;
  }
  return Outcome::kOk;
}

IgtlTracker::Outcome IgtlTracker::skip(Link& link, std::uint64_t size) {
  // Not Socket::Skip(): in 1.11 it loops forever once the server closes mid-body (Receive keeps
  // returning 0 and the remainder never shrinks), and a receive timeout adds 1 to the remainder.
  while (size > 0) {
    const std::size_t chunk = static_cast<std::size_t>(std::min<std::uint64_t>(size, link.scratch.size()));
    if (const Outcome outcome = read_exact(link, link.scratch.data(), chunk); outcome != Outcome::kOk) {
      return outcome;
    }
    size -= chunk;
  }
  return Outcome::kOk;
}

IgtlTracker::Outcome IgtlTracker::read_message(Link& link) {
  igtl::MessageHeader::Pointer header = igtl::MessageHeader::New();
  header->InitPack();
  if (const Outcome outcome = read_exact(link, header->GetPackPointer(), header->GetPackSize());
      outcome != Outcome::kOk) {
    return outcome;
  }
  // The header has no checksum of its own; a version or body size no OpenIGTLink peer sends
  // means the stream is out of step, and only a new connection finds the next header again.
  const auto* raw = static_cast<const unsigned char*>(header->GetPackPointer());
  const std::uint64_t version = big_endian(raw, 2);
  const std::uint64_t body = big_endian(raw + kBodySizeOffset, 8);
  if ((version != 1 && version != 2) || body > config_.max_body_bytes) {
    counters_.skipped.fetch_add(1, std::memory_order_relaxed);
    link.error = "garbled header (version " + std::to_string(version) + ", body " + std::to_string(body) + " bytes)";
    return Outcome::kGarbage;
  }
  header->Unpack();
  const std::string_view type = header->GetDeviceType();
  if (type == "TRANSFORM") {
    const std::string_view device = header->GetDeviceName();
    const auto found = std::find(config_.tools.begin(), config_.tools.end(), device);
    const int tool = found == config_.tools.end() ? -1 : static_cast<int>(found - config_.tools.begin());
    // A configured name with another body size (e.g. a version-2 header's extended header and
    // metadata) is not a body TransformMessage can unpack: it would read past the buffer.
    if (tool >= 0 && body == IGTL_TRANSFORM_SIZE) {
      igtl::TransformMessage::Pointer message = igtl::TransformMessage::New();
      message->SetMessageHeader(header);
      message->AllocatePack();
      if (const Outcome outcome =
              read_exact(link, message->GetPackBodyPointer(), static_cast<std::size_t>(message->GetPackBodySize()));
          outcome != Outcome::kOk) {
        return outcome;
      }
      const auto now = SteadyClock::now();
      if (!(message->Unpack(1) & igtl::MessageHeader::UNPACK_BODY)) {
        counters_.crc_errors.fetch_add(1, std::memory_order_relaxed);
        set_error("igtl " + endpoint() + ": TRANSFORM " + std::string(device) + ": bad CRC, skipped");
        return Outcome::kOk;
      }
      igtl::Matrix4x4 m;
      message->GetMatrix(m);
      Eigen::Matrix3d rotation;
      Eigen::Vector3d position_mm;
      for (int row = 0; row < 3; ++row) {
        for (int col = 0; col < 3; ++col) rotation(row, col) = m[row][col];
        position_mm[row] = m[row][3];
      }
      if (!rotation.allFinite() || !position_mm.allFinite()) {
        counters_.skipped.fetch_add(1, std::memory_order_relaxed);
        set_error("igtl " + endpoint() + ": TRANSFORM " + std::string(device) + ": not finite, skipped");
        return Outcome::kOk;
      }
      ToolPose& pose = pose_[tool];
      pose.status = ToolStatus::kOk;
      pose.position_mm = position_mm;
      pose.rotation = Eigen::Quaterniond(rotation).normalized();
      pose.rms_mm = 0.0;
      seen_[tool] = now;
      publish(now);
      return Outcome::kOk;
    }
    if (tool >= 0) {
      set_error("igtl " + endpoint() + ": TRANSFORM " + std::string(device) + " has a " + std::to_string(body) +
                "-byte body, not 48: skipped");
    }
  }
  // STATUS is PLUS's keep-alive: expected, read past without counting.
  if (type != "STATUS") counters_.skipped.fetch_add(1, std::memory_order_relaxed);
  return skip(link, body);
}

void IgtlTracker::publish(SteadyClock::time_point now) noexcept {
  Slot& slot = frames_.back();
  slot.frame.sequence = ++sequence_;
  slot.frame.received = now;
  slot.frame.device_frame = 0;  // OpenIGTLink has timestamps, no frame numbers
  slot.frame.tools = tools_;
  for (int i = 0; i < tools_; ++i) {
    slot.frame.tool[i] = pose_[i];  // latest() marks the stale ones missing when read
    slot.seen[i] = seen_[i];
  }
  frames_.publish();
  counters_.frames.fetch_add(1, std::memory_order_relaxed);
}

}  // namespace softarm::hardware
