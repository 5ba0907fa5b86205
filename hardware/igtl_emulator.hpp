// An in-process OpenIGTLink server that behaves like PLUS Server towards IgtlTracker (SPEC §8):
// one TRANSFORM per configured name at `rate_hz`, nothing for a tool the pose source reports
// missing, a STATUS keep-alive when nothing else went out for `keepalive`. Messages are packed
// by the igtl message classes (header version 1, CRC64 over the body); the socket is a plain
// POSIX one bound to 127.0.0.1 only (igtl::ServerSocket binds every interface).
//
// One client at a time; after it leaves (or drop_connection()) the next one is accepted. Fault
// injection and counters are thread-safe; the pose source runs on the emulator's thread.
#pragma once

#include <array>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "hardware/drivers.hpp"
#include "hardware/emulator_link.hpp"

namespace softarm::hardware {

// The pose of tool `tool` (index into IgtlEmulatorConfig::tools) at `t_s` seconds since start();
// nullopt: the tool is not visible, and nothing is sent for it. ToolPose::status is not used.
using IgtlPoseSource = std::function<std::optional<ToolPose>(int tool, double t_s)>;

struct IgtlEmulatorConfig {
  std::vector<std::string> tools;                   // TRANSFORM device names, sent in this order
  double rate_hz = 40.0;                            // TRANSFORM rate per tool (PLUS: 20-50 Hz)
  std::chrono::milliseconds keepalive{250};         // STATUS after this long without a message
  std::string unknown_name = "ReferenceToTracker";  // TRANSFORM name the unknown-message fault uses
};

class IgtlEmulator {
 public:
  // Throws std::invalid_argument if a name is empty or longer than 20 characters, or the rate
  // is not positive.
  IgtlEmulator(IgtlEmulatorConfig config, IgtlPoseSource source);
  ~IgtlEmulator();
  IgtlEmulator(const IgtlEmulator&) = delete;
  IgtlEmulator& operator=(const IgtlEmulator&) = delete;

  // Listens on 127.0.0.1 at an ephemeral port and starts serving. Throws std::runtime_error.
  void start();
  void stop() noexcept;
  int port() const noexcept { return port_; }

  // Fault injection.
  // Each tick also sends messages a tracker of `tools` must skip, between the tools' TRANSFORMs:
  // a STRING, a POSITION, a TRANSFORM named unknown_name and a 5003-byte message of the unknown
  // type "SOFTARM_X".
  void set_unknown_messages(bool on) noexcept { unknown_.store(on); }
  // The next `count` TRANSFORMs go out with a position byte flipped after packing, so their
  // CRC64 no longer matches the body.
  void corrupt_next(int count) noexcept { corrupt_.fetch_add(count); }
  // Send nothing at all (not even STATUS) for `duration`; the connection stays open.
  void stall_for(std::chrono::milliseconds duration) noexcept { link_.stall_for(duration); }
  // Close the current client's connection; the next client is accepted.
  void drop_connection() noexcept { link_.drop_connection(); }
  // Send nothing for `tool` while set, as PLUS does for a tool it cannot see.
  void set_tool_missing(int tool, bool missing) noexcept;

  // Counters, monotonic.
  std::uint64_t connections() const noexcept { return link_.connections(); }
  std::uint64_t transforms_sent() const noexcept { return transforms_.load(); }  // intact, of `tools`
  std::uint64_t corrupted_sent() const noexcept { return corrupted_.load(); }
  std::uint64_t unknown_sent() const noexcept { return unknown_sent_.load(); }
  std::uint64_t status_sent() const noexcept { return status_.load(); }
  bool connected() const noexcept { return link_.connected(); }
  // When the last intact TRANSFORM of `tool` went out (the epoch if none).
  SteadyClock::time_point last_sent(int tool) const noexcept;

 private:
  void run();
  bool send_all(const void* data, std::size_t size);  // false: the client is gone
  bool send_tick(double t_s);
  bool send_transform(const std::string& name, const ToolPose& pose, bool corrupt);
  bool send_unknown();
  bool send_status();
  void close_client() noexcept;

  IgtlEmulatorConfig config_;
  IgtlPoseSource source_;
  int listen_fd_ = -1;
  int client_fd_ = -1;  // emulator thread only
  int port_ = 0;
  SteadyClock::time_point start_time_{};
  SteadyClock::time_point last_message_{};  // emulator thread only

  std::thread thread_;
  EmulatorLink link_;
  std::atomic<bool> unknown_{false};
  std::atomic<int> corrupt_{0};
  std::array<std::atomic<bool>, kMaxTools> missing_{};               // [kMaxTools]
  std::array<std::atomic<std::int64_t>, kMaxTools> last_sent_ns_{};  // [kMaxTools]

  std::atomic<std::uint64_t> connections_{0};
  std::atomic<std::uint64_t> transforms_{0};
  std::atomic<std::uint64_t> corrupted_{0};
  std::atomic<std::uint64_t> unknown_sent_{0};
  std::atomic<std::uint64_t> status_{0};
};

}  // namespace softarm::hardware
