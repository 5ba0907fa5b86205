#include "hardware/ndi_emulator.hpp"

#include <fcntl.h>
#include <poll.h>
#include <termios.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <system_error>
#include <utility>

namespace softarm::hardware {
namespace {

using Clock = std::chrono::steady_clock;

[[noreturn]] void throw_errno(const char* what) {
  throw std::system_error(errno, std::generic_category(), std::string("NDI emulator: ") + what);
}

std::string hex2(int value) { return ndi::hex(static_cast<std::uint32_t>(value) & 0xFFu, 2); }

std::string error_reply(ndi::ErrorCode code) { return "ERROR" + hex2(static_cast<int>(code)); }

unsigned speed_to_baud(speed_t speed) noexcept {
  switch (speed) {
    case B9600: return 9600;
    case B19200: return 19200;
    case B38400: return 38400;
    case B57600: return 57600;
    case B115200: return 115200;
    case B230400: return 230400;
    case B460800: return 460800;
    case B921600: return 921600;
    default: return 0;
  }
}

speed_t speed_of(unsigned baud) noexcept {
  for (const speed_t speed : {B9600, B19200, B38400, B57600, B115200, B230400, B460800, B921600})
    if (speed_to_baud(speed) == baud) return speed;
  return B0;
}

// What a receiver set to another rate makes of a reply: as many bytes, none of them '\r'.
void garble(std::string& wire) noexcept {
  for (char& c : wire) c = static_cast<char>(static_cast<unsigned char>(c) | 0x80u);
}

ToolPose default_pose(int tool) {
  ToolPose pose;
  pose.status = ToolStatus::kOk;
  pose.position_mm = Eigen::Vector3d(50.0 * tool, 20.0, -200.0);
  return pose;
}

}  // namespace

NdiEmulator::NdiEmulator(NdiEmulatorConfig config, NdiPoseSource poses)
    : config_(config), poses_(std::move(poses)), epoch_(Clock::now()) {
  if (config_.tools < 0 || config_.stale_handles < 0 || config_.tools + config_.stale_handles > ndi::kMaxHandles ||
      config_.first_handle < 1 || config_.first_handle + config_.tools + config_.stale_handles > 0x100 ||
      !(config_.frame_rate_hz > 0.0) || speed_of(config_.initial_baud) == B0 || config_.reset_time.count() < 0) {
    throw std::invalid_argument("NDI emulator: bad configuration");
  }
  missing_.assign(static_cast<std::size_t>(config_.tools), false);
  out_of_volume_.assign(static_cast<std::size_t>(config_.tools), false);

  master_fd_ = ::posix_openpt(O_RDWR | O_NOCTTY);
  if (master_fd_ < 0) throw_errno("posix_openpt");
  char name[128];
  if (::grantpt(master_fd_) != 0 || ::unlockpt(master_fd_) != 0 || ::ptsname_r(master_fd_, name, sizeof name) != 0) {
    const int err = errno;
    ::close(master_fd_);
    errno = err;
    throw_errno("grantpt/unlockpt/ptsname");
  }
  slave_path_ = name;
  // Holding the slave open ourselves keeps the master from seeing a hang-up whenever the driver
  // closes its side (stop(), a restart); the raw mode also means no echo before the driver opens.
  keep_open_fd_ = ::open(name, O_RDWR | O_NOCTTY | O_CLOEXEC);
  termios tio{};
  if (keep_open_fd_ < 0 || ::tcgetattr(keep_open_fd_, &tio) != 0) {
    const int err = errno;
    if (keep_open_fd_ >= 0) ::close(keep_open_fd_);
    ::close(master_fd_);
    errno = err;
    throw_errno("open slave");
  }
  ::cfmakeraw(&tio);
  ::cfsetspeed(&tio, B9600);
  ::tcsetattr(keep_open_fd_, TCSANOW, &tio);
  ::fcntl(master_fd_, F_SETFL, ::fcntl(master_fd_, F_GETFL) | O_NONBLOCK);
  ::fcntl(master_fd_, F_SETFD, FD_CLOEXEC);
  if (::pipe2(wake_, O_CLOEXEC | O_NONBLOCK) != 0) {
    const int err = errno;
    ::close(keep_open_fd_);
    ::close(master_fd_);
    errno = err;
    throw_errno("pipe2");
  }

  baud_ = config_.initial_baud;
  if (config_.start_tracking) {
    allocate_ports();
    for (Port& p : ports_) p.initialised = p.enabled = p.tool >= 0;
    initialised_ = true;
    tracking_ = true;
  }
  thread_ = std::thread([this] { run(); });
}

NdiEmulator::~NdiEmulator() {
  {
    std::lock_guard lock(state_mutex_);
    stop_ = true;
  }
  sleep_cv_.notify_all();
  [[maybe_unused]] const auto n = ::write(wake_[1], "x", 1);
  if (thread_.joinable()) thread_.join();
  for (const int fd : {master_fd_, keep_open_fd_, wake_[0], wake_[1]}) {
    if (fd >= 0) ::close(fd);
  }
}

// ---------------------------------------------------------------------------------------------
// Faults and observation

void NdiEmulator::corrupt_crc(int replies) {
  std::lock_guard lock(state_mutex_);
  crc_faults_ = std::max(0, replies);
}

void NdiEmulator::stall(std::chrono::milliseconds duration) {
  std::lock_guard lock(state_mutex_);
  stall_until_ = Clock::now() + duration;
}

void NdiEmulator::garbage(int replies, std::string bytes) {
  std::lock_guard lock(state_mutex_);
  garbage_count_ = std::max(0, replies);
  garbage_bytes_ = std::move(bytes);
}

void NdiEmulator::reply_error(std::uint8_t code, std::string command, int times) {
  std::lock_guard lock(state_mutex_);
  error_code_ = code;
  error_command_ = std::move(command);
  error_times_ = std::max(0, times);
}

void NdiEmulator::set_missing(int tool, bool missing) {
  std::lock_guard lock(state_mutex_);
  if (tool >= 0 && tool < config_.tools) missing_[static_cast<std::size_t>(tool)] = missing;
}

void NdiEmulator::set_out_of_volume(int tool, bool out) {
  std::lock_guard lock(state_mutex_);
  if (tool >= 0 && tool < config_.tools) out_of_volume_[static_cast<std::size_t>(tool)] = out;
}

void NdiEmulator::set_reply_delay(std::chrono::milliseconds delay) {
  std::lock_guard lock(state_mutex_);
  reply_delay_ = delay;
}

void NdiEmulator::clear_faults() {
  std::lock_guard lock(state_mutex_);
  crc_faults_ = 0;
  garbage_count_ = 0;
  error_times_ = 0;
  stall_until_ = {};
  reply_delay_ = std::chrono::milliseconds(0);
  std::fill(missing_.begin(), missing_.end(), false);
  std::fill(out_of_volume_.begin(), out_of_volume_.end(), false);
}

void NdiEmulator::power_cycle() {
  std::lock_guard lock(state_mutex_);
  initialised_ = tracking_ = false;
  ports_.clear();
  baud_ = ndi::kResetBaud;
}

void NdiEmulator::hang_up() {
  std::unique_lock lock(state_mutex_);
  hang_up_requested_ = true;
  sleep_cv_.notify_all();
  [[maybe_unused]] const auto n = ::write(wake_[1], "x", 1);
  hung_up_cv_.wait(lock, [this] { return hung_up_ || stop_; });
}

std::vector<NdiEmulatorCommand> NdiEmulator::commands() const {
  std::lock_guard lock(log_mutex_);
  return log_;
}

bool NdiEmulator::wait_for_command(std::string_view text, std::chrono::milliseconds timeout, std::size_t from) const {
  std::unique_lock lock(log_mutex_);
  return log_cv_.wait_for(lock, timeout, [&] {
    for (std::size_t i = from; i < log_.size(); ++i) {
      if (log_[i].text == text) return true;
    }
    return false;
  });
}

NdiEmulatorStats NdiEmulator::stats() const {
  std::lock_guard lock(state_mutex_);
  NdiEmulatorStats s = stats_;
  s.crc_faults_left = crc_faults_;
  s.garbage_left = garbage_count_;
  s.errors_left = error_times_;
  return s;
}

bool NdiEmulator::tracking() const {
  std::lock_guard lock(state_mutex_);
  return tracking_;
}

unsigned NdiEmulator::baud() const {
  std::lock_guard lock(state_mutex_);
  return baud_;
}

double NdiEmulator::now_s() const noexcept { return std::chrono::duration<double>(Clock::now() - epoch_).count(); }

std::uint32_t NdiEmulator::frame() const noexcept {
  return static_cast<std::uint32_t>(std::floor(now_s() * config_.frame_rate_hz));
}

unsigned NdiEmulator::line_baud() const noexcept {
  // On Linux the master's terminal settings are the slave's: the rate the driver set.
  termios tio{};
  if (master_fd_ < 0 || ::tcgetattr(master_fd_, &tio) != 0) return 0;
  return speed_to_baud(::cfgetospeed(&tio));
}

// ---------------------------------------------------------------------------------------------
// The device

void NdiEmulator::run() noexcept {
  char buf[512];
  for (;;) {
    {
      std::lock_guard lock(state_mutex_);
      if (stop_) return;
      if (hang_up_requested_ && !hung_up_) {
        ::close(master_fd_);
        ::close(keep_open_fd_);
        master_fd_ = keep_open_fd_ = -1;
        hung_up_ = true;
        hung_up_cv_.notify_all();
      }
    }
    pollfd fds[2] = {{wake_[0], POLLIN, 0}, {master_fd_, POLLIN, 0}};
    const nfds_t n = master_fd_ >= 0 ? 2 : 1;
    if (::poll(fds, n, -1) < 0) continue;  // EINTR
    if (fds[0].revents & POLLIN) {
      while (::read(wake_[0], buf, sizeof buf) > 0) {
      }
      continue;
    }
    if (n < 2) continue;
    if (fds[1].revents & POLLIN) {
      const ssize_t got = ::read(master_fd_, buf, sizeof buf);
      if (got <= 0) continue;
      {
        // Sent at another rate: framing errors, and the command they were part of is lost.
        std::lock_guard lock(state_mutex_);
        if (line_baud() != baud_) {
          stats_.framing_errors += static_cast<std::uint64_t>(got);
          input_.clear();
          continue;
        }
      }
      input_.append(buf, static_cast<std::size_t>(got));
      for (std::size_t cr; (cr = input_.find('\r')) != std::string::npos;) {
        const std::string line = input_.substr(0, cr);
        input_.erase(0, cr + 1);
        try {
          serve(line);
        } catch (...) {  // a pose source that threw, or no memory: this command goes unanswered
        }
      }
      if (input_.size() > 4096) input_.clear();  // noise without '\r'
    } else if (fds[1].revents & (POLLHUP | POLLERR)) {
      std::this_thread::sleep_for(std::chrono::milliseconds(5));  // cannot spin on a hung line
    }
  }
}

NdiEmulator::Port* NdiEmulator::find_port(std::string_view hex) {
  std::uint32_t handle = 0;
  if (hex.size() != 2 || !ndi::parse_hex(hex, handle)) return nullptr;
  for (Port& p : ports_) {
    if (static_cast<std::uint32_t>(p.handle) == handle) return &p;
  }
  return nullptr;
}

void NdiEmulator::allocate_ports() {
  ports_.clear();
  for (int i = 0; i < config_.tools; ++i) ports_.push_back({config_.first_handle + i, i, false, false});
  for (int k = 0; k < config_.stale_handles; ++k) {
    ports_.push_back({config_.first_handle + config_.tools + k, -1, false, false});
  }
}

void NdiEmulator::serve(std::string_view line) {
  ndi::Command cmd;
  const ndi::ParseError parsed = ndi::parse_command(line, cmd);
  {
    NdiEmulatorCommand entry;
    entry.text = cmd.has_crc ? std::string(cmd.name) + ":" + std::string(cmd.params) : std::string(line);
    entry.baud = line_baud();
    std::lock_guard lock(log_mutex_);
    // A long session (softarm emulate) polls TX 40 times a second: past kMaxLoggedCommands only
    // the other commands are kept, so the log stays small and its indices stay valid.
    if (log_.size() < kMaxLoggedCommands || cmd.name != "TX") log_.push_back(std::move(entry));
  }
  log_cv_.notify_all();

  std::string payload;
  unsigned new_baud = 0;
  bool want_tx = false;
  bool reset = false;
  std::chrono::milliseconds delay{0};
  {
    std::lock_guard lock(state_mutex_);
    if (Clock::now() < stall_until_) {
      ++stats_.unanswered;
      return;
    }
    delay = reply_delay_;
    if (parsed != ndi::ParseError::kNone) {
      payload = error_reply(ndi::ErrorCode::kInvalidCommand);
    } else if (cmd.has_crc && !cmd.crc_ok) {
      ++stats_.bad_command_crcs;
      payload = error_reply(ndi::ErrorCode::kBadCommandCrc);
    } else if (error_times_ > 0 && (error_command_.empty() || error_command_ == cmd.name)) {
      --error_times_;
      payload = error_reply(static_cast<ndi::ErrorCode>(error_code_));
    } else {
      payload = answer(cmd, new_baud);
      want_tx = payload.empty();
      reset = cmd.name == "RESET";
      if (reset) delay += config_.reset_time;
    }
  }
  // Outside the lock: the pose source may take its time (or read other state of the caller's).
  if (want_tx) payload = tx_payload();
  if (delay.count() > 0) {
    std::unique_lock lock(state_mutex_);
    if (sleep_cv_.wait_for(lock, delay, [this] { return stop_ || hang_up_requested_; })) return;
  }
  if (reset) {
    std::lock_guard lock(state_mutex_);
    baud_ = ndi::kResetBaud;
  }
  // The OKAY goes out at the old rate; from then on the device listens at the new one. The
  // switch is made before the reply's bytes are written, so whoever has read the OKAY sees it.
  send(std::move(payload), new_baud);
}

std::string NdiEmulator::answer(const ndi::Command& cmd, unsigned& new_baud) {
  using ndi::ErrorCode;
  const std::string_view name = cmd.name;
  const std::string_view p = cmd.params;

  if (name == "INIT") {
    if (tracking_) return error_reply(ErrorCode::kInvalidInMode);
    if (!p.empty()) return error_reply(ErrorCode::kWrongParameterCount);
    if (!initialised_) allocate_ports();
    initialised_ = true;
    return "OKAY";
  }
  if (name == "RESET") {
    // The answer comes reset_time later, at 9600 (serve() switches after the wait).
    initialised_ = tracking_ = false;
    ports_.clear();
    return "RESET";
  }
  if (name == "COMM") {
    // Only 8N1 without handshake, at the two rates HARDWARE.md documents.
    new_baud = ndi::baud_of_comm(p);
    if (new_baud == 0) return error_reply(ErrorCode::kWrongParameterCount);
    return "OKAY";
  }
  if (name == "BEEP") return "1";
  if (name == "VER") return "softarm NDI emulator";

  const bool known = name == "PHSR" || name == "PHF" || name == "PINIT" || name == "PENA" || name == "TSTART" ||
                     name == "TSTOP" || name == "TX";
  if (!known) return error_reply(ErrorCode::kInvalidCommand);
  if (!initialised_) return error_reply(ErrorCode::kSystemNotInitialised);

  if (name == "PHSR") {
    if (p.size() != 2 || p[0] != '0' || p[1] < '0' || p[1] > '4') {
      return error_reply(ErrorCode::kWrongParameterCount);
    }
    const char which = p[1];
    ndi::PortHandleList list;
    for (const Port& port : ports_) {
      const bool stale = port.tool < 0;
      const bool listed = which == '0' || (which == '1' && stale) || (which == '2' && !stale && !port.initialised) ||
                          (which == '3' && !stale && port.initialised && !port.enabled) ||
                          (which == '4' && port.enabled);
      if (!listed) continue;
      const auto status = static_cast<std::uint16_t>((stale ? 0 : ndi::kPortToolInPort) |
                                                     (port.initialised ? ndi::kPortInitialised : 0) |
                                                     (port.enabled ? ndi::kPortEnabled : 0));
      list.entries[static_cast<std::size_t>(list.count++)] = {static_cast<ndi::PortHandle>(port.handle), status};
    }
    return ndi::format_phsr(list);
  }
  if (name == "TX") {
    if (!tracking_) return error_reply(ErrorCode::kInvalidInMode);
    if (!p.empty() && p != "0001") return error_reply(ErrorCode::kWrongParameterCount);
    return {};  // built by tx_payload(), outside the lock
  }
  if (name == "TSTOP") {
    if (!tracking_) return error_reply(ErrorCode::kInvalidInMode);
    tracking_ = false;
    return "OKAY";
  }
  // Setup-mode commands.
  if (tracking_) return error_reply(ErrorCode::kInvalidInMode);
  if (name == "TSTART") {
    tracking_ = true;
    return "OKAY";
  }
  Port* port = find_port(p.substr(0, 2));
  if (port == nullptr) return error_reply(ErrorCode::kInvalidPortHandle);
  if (name == "PHF") {
    if (p.size() != 2) return error_reply(ErrorCode::kWrongParameterCount);
    ports_.erase(ports_.begin() + (port - ports_.data()));
    return "OKAY";
  }
  if (name == "PINIT") {
    if (p.size() != 2) return error_reply(ErrorCode::kWrongParameterCount);
    if (port->tool < 0) return error_reply(ErrorCode::kInvalidPortHandle);
    port->initialised = true;
    return "OKAY";
  }
  // PENA:hhX, X = S(tatic) / D(ynamic) / B(utton box).
  if (p.size() != 3 || (p[2] != 'S' && p[2] != 'D' && p[2] != 'B')) {
    return error_reply(ErrorCode::kWrongParameterCount);
  }
  if (!port->initialised) return error_reply(ErrorCode::kNotInitialised);
  port->enabled = true;
  return "OKAY";
}

std::string NdiEmulator::tx_payload() {
  struct Query {
    int handle;
    int tool;
    bool missing;
    bool out;
  };
  std::vector<Query> queries;
  {
    std::lock_guard lock(state_mutex_);
    for (const Port& port : ports_) {
      if (!port.enabled || port.tool < 0) continue;
      const auto t = static_cast<std::size_t>(port.tool);
      queries.push_back({port.handle, port.tool, missing_[t], out_of_volume_[t]});
    }
  }
  const double t_s = now_s();
  ndi::TxReply reply;
  for (const Query& q : queries) {
    ndi::TxRecord& r = reply.records[static_cast<std::size_t>(reply.count++)];
    const ToolPose pose = poses_ ? poses_(q.tool, t_s) : default_pose(q.tool);
    r.handle = static_cast<ndi::PortHandle>(q.handle);
    r.port_status = ndi::kPortToolInPort | ndi::kPortInitialised | ndi::kPortEnabled;
    r.frame = frame();
    r.has_status = true;
    if (q.missing || pose.status == ToolStatus::kMissing) {
      r.state = ndi::HandleState::kMissing;
    } else if (pose.status == ToolStatus::kDisabled) {
      r.state = ndi::HandleState::kDisabled;
      r.has_status = false;
    } else {
      r.state = ndi::HandleState::kValid;
      const Eigen::Quaterniond rot = pose.rotation.normalized();
      r.q = {rot.w(), rot.x(), rot.y(), rot.z()};
      r.position_mm = {pose.position_mm.x(), pose.position_mm.y(), pose.position_mm.z()};
      r.rms_mm = pose.rms_mm;
      if (q.out || pose.status == ToolStatus::kOutOfVolume) r.port_status |= ndi::kPortOutOfVolume;
    }
  }
  return ndi::format_tx(reply);
}

void NdiEmulator::send(std::string payload, unsigned then_baud) {
  std::string wire;
  {
    std::lock_guard lock(state_mutex_);
    if (hang_up_requested_ || stop_) return;
    if (garbage_count_ > 0) {
      --garbage_count_;
      wire = garbage_bytes_;
    }
    std::string framed = ndi::frame_reply(payload);
    if (crc_faults_ > 0) {
      --crc_faults_;
      framed.replace(framed.size() - 5, 4, ndi::hex(ndi::crc16(payload) ^ 0x5A5Au, 4));
    }
    wire += framed;
    if (line_baud() != baud_) {
      garble(wire);
      ++stats_.garbled_replies;
    }
    ++stats_.replies;
    if (then_baud != 0) baud_ = then_baud;
  }
  // The slave's input queue is bounded; a driver that stopped reading loses the reply, as it
  // would on a real line.
  std::string_view rest = wire;
  const auto deadline = Clock::now() + std::chrono::milliseconds(200);
  while (!rest.empty() && Clock::now() < deadline) {
    const ssize_t n = ::write(master_fd_, rest.data(), rest.size());
    if (n > 0) {
      rest.remove_prefix(static_cast<std::size_t>(n));
    } else if (n < 0 && errno != EAGAIN && errno != EINTR) {
      return;
    } else {
      pollfd fd{master_fd_, POLLOUT, 0};
      ::poll(&fd, 1, 10);
    }
  }
}

}  // namespace softarm::hardware
