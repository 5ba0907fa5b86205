// The NDI Combined API tracker (Aurora; also Polaris) over a serial line (SPEC §8), after
// HARDWARE.md "NDI Combined API over serial".
//
// start(): open at 9600 8N1; INIT: (if it fails: serial break or soft RESET, wait for RESET, INIT:
// again); COMM to the streaming rate (OKAY at the old rate, then switch); free stale port handles
// (PHSR:01 + PHF); PINIT until PHSR:02 lists none; PENA:hhD (dynamic) every PHSR:03 handle; bind
// the tools to the handles PHSR:04 lists as enabled; TSTART:. Then the I/O thread polls TX:0001
// at poll_rate_hz and publishes each reply as a TrackerFrame through a triple buffer, so latest()
// never waits.
//
// Faults while streaming: a CRC error or a timeout is retried once; if the retry fails too the
// poll counts as failed and health() becomes kRecovering (polling goes on); a good reply brings
// kOk back; max_consecutive_failures failed polls in a row give kFailed (the thread stops polling
// until stop() + start()). ERRORxx replies count as device errors and failed polls (no retry: the
// device understood the command). Bytes in front of a reply, or lines of bytes no reply can hold,
// are skipped and counted. A MISSING tool or one out of the volume keeps the frame: that tool's
// ToolStatus says so.
//
// The driver does not reopen a line that hung up (a USB adapter unplugged): the polls fail until
// kFailed.
#pragma once

#include <atomic>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

#include "hardware/drivers.hpp"
#include "hardware/handoff.hpp"
#include "hardware/ndi_protocol.hpp"
#include "hardware/serial_port.hpp"

namespace softarm::hardware {

struct NdiConfig {
  std::string device;                 // serial device, e.g. "/dev/ttyUSB0"
  unsigned baud = 115200;             // streaming rate after COMM: 115200 (COMM:50000) or 921600 (COMM:60000)
  // Tool i (FMA i) is the tool on port handle port_handles[i]. Empty: the enabled handles in the
  // order PHSR:04 lists them, the first `tools` of them.
  std::vector<int> port_handles;
  int tools = 0;                      // with empty port_handles: how many (0: all, at most kMaxTools)
  std::chrono::milliseconds reply_timeout{500};        // every command but the slow ones
  std::chrono::milliseconds slow_reply_timeout{3000};  // INIT:, RESET, TSTART: (GUESS: seconds on a real device)
  std::chrono::milliseconds baud_switch_delay{100};    // after COMM's OKAY, before the switch (GUESS)
  double poll_rate_hz = 40.0;         // the Aurora's update rate
  // If INIT: fails: true sends a soft "RESET " at 9600 (works on a pseudo-terminal and on a device
  // that listens at 9600); false sends a serial break (the hardware reset; a no-op on a pty).
  bool soft_reset = false;
  int max_consecutive_failures = 20;  // failed polls in a row before kFailed (0.5 s at 40 Hz)
};

class NdiTracker final : public Tracker {
 public:
  // Throws DeviceError if the configuration is unusable (no device, unsupported baud, bad handles,
  // rate not positive).
  explicit NdiTracker(NdiConfig config);
  ~NdiTracker() override;

  void start() override;
  void stop() noexcept override;

  // One reader at a time (the control loop), as the triple buffer requires.
  bool latest(TrackerFrame& out) noexcept override;
  std::string name() const override { return "ndi"; }

  // Not real-time: the handles the tools were bound to at start() (tool order).
  std::vector<int> tool_handles() const;

 private:
  enum class Outcome : std::uint8_t { kOk, kDeviceError, kCrcError, kMalformed, kTimeout, kIoError };

  struct Exchange {
    Outcome outcome = Outcome::kTimeout;
    std::string payload;               // kOk / kMalformed: the payload; kCrcError: the whole line
    std::size_t skipped_bytes = 0;     // garbage in front of the payload
    ndi::ErrorCode error{};            // kDeviceError
    ndi::ParseError parse_error{};     // kMalformed
    std::string detail;                // kIoError: the system's message
    SteadyClock::time_point received{};
  };

  // One command ("NAME:params"), its reply checked and then parsed by parse(payload) ->
  // ndi::ParseError; retried once after a CRC error, a timeout or an unparsable reply. Counts
  // what happened.
  template <typename Parse>
  Exchange request(std::string_view command, std::chrono::milliseconds timeout, Parse&& parse);
  // One attempt: flush input, send `wire`, read the reply.
  Exchange attempt(std::string_view wire, std::chrono::milliseconds timeout);
  // Lines until one carries a valid CRC (skipping lines of garbage) or the deadline.
  Exchange read_reply(SteadyClock::time_point deadline);

  // Start-up steps; each throws DeviceError naming the step and the device's answer.
  void startup();
  void expect_okay(std::string_view command, std::chrono::milliseconds timeout);
  Exchange init();
  void reset_device(const std::string& init_answer);
  ndi::PortHandleList phsr(int which);
  // The device's answer in words, e.g. "replied ERROR0C (invalid in current mode)".
  static std::string describe(const Exchange& ex, std::chrono::milliseconds timeout);
  [[noreturn]] static void fail_step(std::string_view command, const Exchange& ex,
                                     std::chrono::milliseconds timeout);

  void run() noexcept;
  bool poll_once();
  void publish(const ndi::TxReply& reply, SteadyClock::time_point received) noexcept;

  NdiConfig config_;
  SerialPort port_;
  std::vector<int> handles_;  // tool i -> port handle

  std::thread thread_;
  StopSignal stop_;

  TripleBuffer<TrackerFrame> frames_;
  std::uint64_t sequence_ = 0;   // I/O thread only; counts from construction, across restarts
  std::uint16_t last_system_status_ = 0;
  ndi::TxReply tx_{};            // the I/O thread's parse target (large: kept off the stack)
  std::string line_;             // the I/O thread's read buffer, reused
};

}  // namespace softarm::hardware
