// An NDI Combined API device on a pseudo-terminal, for tests and simulation (SPEC §8): give
// device_path() to NdiTracker as its serial device. Its own thread answers every command the
// driver sends, in both forms (HARDWARE.md: "NAME:params" + CRC, or "NAME params" without), like
// a device would: INIT, COMM, RESET (soft), PHSR, PHF, PINIT, PENA, TSTART, TSTOP, TX:0001, BEEP,
// VER; ERROR04 for a bad command CRC, ERROR0C for a command invalid in the current mode (e.g. TX
// before TSTART), ERROR10 before INIT.
//
// Poses come from a pose source called on the emulator's thread at each TX; the frame counter
// runs at frame_rate_hz of the emulator's own clock. Faults can be injected at run time from any
// thread (thread-safe); each applies from the next command on.
//
// Line speed, strictly: a pseudo-terminal moves bytes at any speed, but it carries the termios
// speed the driver set, which the emulator reads (tcgetattr on the master) for every chunk of
// bytes it receives and every reply it sends. As on a UART, bytes the driver sent at a rate other
// than the device's are framing errors: the device drops them and the partial command they
// belong to (stats().framing_errors); a reply sent while the driver's side is set to another rate
// arrives as junk bytes without a '\r' (stats().garbled_replies). The device listens at 9600
// after power-up (or at initial_baud), switches after COMM's OKAY, and comes back to 9600 after
// RESET (its answer comes reset_time later, at 9600). A serial break never reaches the emulator
// (a pty cannot carry one). commands() records the commands the device understood, with the
// rate the driver had set.
#pragma once

#include <chrono>
#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <mutex>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

#include "hardware/drivers.hpp"
#include "hardware/ndi_protocol.hpp"

namespace softarm::hardware {

struct NdiEmulatorConfig {
  int tools = 2;  // ports with a tool; tool i on port handle first_handle + i
  int first_handle = 0x0A;
  int stale_handles = 0;         // handles a previous session left for PHSR:01 + PHF (after INIT)
  double frame_rate_hz = 40.0;   // the Aurora's update rate
  bool start_tracking = false;   // as if a previous session ended without TSTOP: (INIT: -> ERROR0C)
  unsigned initial_baud = 9600;  // the rate it listens at first (115200: left there by a session's COMM)
  // From RESET to its answer (a real Aurora: seconds); longer than the driver's baud switch delay.
  std::chrono::milliseconds reset_time{200};
};

// Tool i's pose at t_s seconds of the emulator's clock. The status is honoured: kMissing is
// reported MISSING, kOutOfVolume sets port status 0x40, kDisabled is reported DISABLED.
using NdiPoseSource = std::function<ToolPose(int tool, double t_s)>;

struct NdiEmulatorCommand {
  std::string text;   // "NAME:params" (CRC form, CRC removed) or "NAME params" (plain form)
  unsigned baud = 0;  // the rate the driver's side of the line was set to when it arrived
};

struct NdiEmulatorStats {
  std::uint64_t replies = 0;           // replies written
  std::uint64_t unanswered = 0;        // commands dropped by a stall
  std::uint64_t bad_command_crcs = 0;  // ERROR04 replies
  std::uint64_t framing_errors = 0;    // bytes received at a rate other than the device's (dropped)
  std::uint64_t garbled_replies = 0;   // replies sent while the driver's side was at another rate
  int crc_faults_left = 0;
  int garbage_left = 0;
  int errors_left = 0;
};

class NdiEmulator {
 public:
  // Line noise: bytes no reply can hold (a NUL among them), then printable junk.
  static constexpr std::string_view kDefaultGarbage{"\x13\xfe\x00~noise", 9};
  // commands() keeps every command up to this many, then every command but TX.
  static constexpr std::size_t kMaxLoggedCommands = 10000;

  // Throws std::system_error if no pseudo-terminal can be made. Without a pose source, tool i
  // holds still at (50 i, 20, -200) mm with the identity rotation.
  explicit NdiEmulator(NdiEmulatorConfig config = {}, NdiPoseSource poses = {});
  ~NdiEmulator();
  NdiEmulator(const NdiEmulator&) = delete;
  NdiEmulator& operator=(const NdiEmulator&) = delete;

  // The pseudo-terminal's slave side: the driver's serial device.
  const std::string& device_path() const noexcept { return slave_path_; }

  // Faults.
  void corrupt_crc(int replies);                   // the next N replies carry a wrong CRC
  void stall(std::chrono::milliseconds duration);  // commands arriving meanwhile get no reply
  void garbage(int replies, std::string bytes = std::string(kDefaultGarbage));  // sent before each
  // ERRORxx instead of the next `times` replies to `command` (a name such as "PENA"; empty: any).
  void reply_error(std::uint8_t code, std::string command = {}, int times = 1);
  void set_missing(int tool, bool missing);
  void set_out_of_volume(int tool, bool out);
  void set_reply_delay(std::chrono::milliseconds delay);  // every reply this much later
  void clear_faults();                                    // all of the above off
  // Power off and on: not initialised, not tracking, no ports, listening at 9600 (what the driver
  // meets after a power glitch or a device that reset itself).
  void power_cycle();
  // Closes the master side for good: the driver's reads and writes fail (EIO). Returns when done.
  void hang_up();

  // Observation.
  std::vector<NdiEmulatorCommand> commands() const;
  // Waits until a command whose text is `text` arrived at index >= from; false at the timeout.
  bool wait_for_command(std::string_view text, std::chrono::milliseconds timeout, std::size_t from = 0) const;
  NdiEmulatorStats stats() const;
  bool tracking() const;
  unsigned baud() const;                 // the rate the emulated device listens at
  std::uint32_t frame() const noexcept;  // the frame counter now

 private:
  struct Port {
    int handle = 0;
    int tool = -1;  // -1: a stale handle to be freed
    bool initialised = false;
    bool enabled = false;
  };

  void run() noexcept;
  void serve(std::string_view line);
  // The reply payload for a well-formed command (state_mutex_ held).
  std::string answer(const ndi::Command& cmd, unsigned& new_baud);
  std::string tx_payload();
  // then_baud != 0: switch the line speed to it once the reply is framed at the old one.
  void send(std::string payload, unsigned then_baud = 0);
  unsigned line_baud() const noexcept;
  double now_s() const noexcept;
  Port* find_port(std::string_view hex);
  void allocate_ports();

  NdiEmulatorConfig config_;
  NdiPoseSource poses_;
  std::chrono::steady_clock::time_point epoch_;
  int master_fd_ = -1;
  int keep_open_fd_ = -1;   // our own slave descriptor: the master never sees the driver's close
  int wake_[2] = {-1, -1};  // wakes the thread for stop / hang-up
  std::string slave_path_;
  std::thread thread_;

  // Device state and faults.
  mutable std::mutex state_mutex_;
  std::condition_variable sleep_cv_;  // interruptible reply delays
  bool stop_ = false;
  bool hang_up_requested_ = false;
  bool hung_up_ = false;
  std::condition_variable hung_up_cv_;
  bool initialised_ = false;
  bool tracking_ = false;
  unsigned baud_ = 9600;
  std::vector<Port> ports_;
  int crc_faults_ = 0;
  int garbage_count_ = 0;
  std::string garbage_bytes_;
  int error_times_ = 0;
  std::uint8_t error_code_ = 0;
  std::string error_command_;
  std::chrono::steady_clock::time_point stall_until_{};
  std::chrono::milliseconds reply_delay_{0};
  std::vector<bool> missing_;
  std::vector<bool> out_of_volume_;
  NdiEmulatorStats stats_;

  mutable std::mutex log_mutex_;
  mutable std::condition_variable log_cv_;
  std::vector<NdiEmulatorCommand> log_;

  std::string input_;  // the thread's partial command line
};

}  // namespace softarm::hardware
