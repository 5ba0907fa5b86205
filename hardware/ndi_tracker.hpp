// The NDI Combined API tracker (Aurora; also Polaris) over a serial line (SPEC §8), after
// HARDWARE.md "NDI Combined API over serial".
//
// start(): open the line and find the device at the rate the previous session left it: VER:4 at
// the configured streaming rate (a crash, or a stop that sent only TSTOP:), then at 9600 (power-
// up, a reset, a clean stop), with a serial break in between unless soft_reset (the break resets
// the device from any rate; it answers RESET at 9600). Any answer to VER, an ERRORxx included,
// means the device listens at that rate. There INIT: (if it fails, a device still tracking: soft
// RESET at that rate or a serial break, its RESET at 9600, INIT: again); COMM to the streaming
// rate (OKAY at the old rate, then switch); free stale port handles (PHSR:01 + PHF); PINIT until
// PHSR:02 lists none; PENA:hhD (dynamic) every PHSR:03 handle; bind the tools to the handles
// PHSR:04 lists as enabled; TSTART:. Then the I/O thread polls TX:0001 at poll_rate_hz and
// publishes each reply as a TrackerFrame through a triple buffer, so latest() never waits.
//
// Faults while streaming: a CRC error or a timeout is retried once; if the retry fails too the
// poll counts as failed and health() becomes kRecovering (polling goes on); a good reply brings
// kOk back. ERRORxx replies count as device errors and failed polls (no retry: the device
// understood the command). Bytes in front of a reply, or lines of bytes no reply can hold, are
// skipped and counted. A MISSING tool or one out of the volume keeps the frame: that tool's
// ToolStatus says so.
//
// Recovery: after max_consecutive_failures failed polls in a row, or recover_after without a good
// one, whichever comes first, polling cannot help (a device that reset or power-cycled and
// listens at 9600, one that left tracking, a line that hung up): the I/O thread re-initialises
// the device as start() does, from reopening the line (a USB adapter unplugged and back) to
// TSTART:, the tools bound to the handles start() found. If that fails it tries again after a
// backoff doubling from backoff_min to backoff_max, for as long as it runs; health stays
// kRecovering meanwhile and `reconnects` counts the re-initialisations that worked. It never
// gives up: kFailed only if the I/O thread itself dies (out of memory).
//
// stop(): TSTOP:, then COMM:00000, so the device waits at 9600 for the next session; a
// re-initialisation in progress is cut short (stop() never sits out its timeouts).
#pragma once

#include <atomic>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <mutex>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

#include "hardware/drivers.hpp"
#include "hardware/ndi_protocol.hpp"
#include "hardware/serial_port.hpp"
#include "rt/handoff.hpp"

namespace softarm::hardware {

struct NdiConfig {
  std::string device;      // serial device, e.g. "/dev/ttyUSB0"
  unsigned baud = 115200;  // streaming rate after COMM: 115200 (COMM:50000) or 921600 (COMM:60000)
  // Tool i (FMA i) is the tool on port handle port_handles[i]. Empty: the enabled handles in the
  // order PHSR:04 lists them, the first `tools` of them.
  std::vector<int> port_handles;
  int tools = 0;                                       // with empty port_handles: how many (0: all, at most kMaxTools)
  std::chrono::milliseconds reply_timeout{500};        // every command but the slow ones
  std::chrono::milliseconds slow_reply_timeout{3000};  // INIT:, RESET, TSTART: (GUESS: seconds on a real device)
  std::chrono::milliseconds baud_switch_delay{100};    // after COMM's OKAY or a soft RESET, before the switch (GUESS)
  double poll_rate_hz = 40.0;                          // the Aurora's update rate
  // If INIT: fails: true sends a soft "RESET " at 9600 (works on a pseudo-terminal and on a device
  // that listens at 9600); false sends a serial break (the hardware reset; a no-op on a pty).
  bool soft_reset = false;
  // Re-initialise the device after this many failed polls in a row (0.5 s at 40 Hz of fast
  // failures) or after recover_after without a good poll (timeouts), whichever comes first.
  int max_consecutive_failures = 20;
  std::chrono::milliseconds recover_after{1000};
  // After a failed re-initialisation, doubled per failure: a few questions on an idle line cost
  // nothing, and the next try comes within a second of the device being back.
  std::chrono::milliseconds backoff_min{50};
  std::chrono::milliseconds backoff_max{1000};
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

  // Not real-time, any thread: the handles the tools were bound to at start() (tool order).
  std::vector<int> tool_handles() const;

 private:
  enum class Outcome : std::uint8_t { kOk, kDeviceError, kCrcError, kMalformed, kTimeout, kIoError };

  struct Exchange {
    Outcome outcome = Outcome::kTimeout;
    std::string payload;            // kOk / kMalformed: the payload; kCrcError: the whole line
    std::size_t skipped_bytes = 0;  // garbage in front of the payload
    ndi::ErrorCode error{};         // kDeviceError
    ndi::ParseError parse_error{};  // kMalformed
    std::string detail;             // kIoError: the system's message
    SteadyClock::time_point received{};
  };

  // One command ("NAME:params"), its reply checked and then parsed by parse(payload) ->
  // ndi::ParseError; retried once after a CRC error, a timeout or an unparsable reply. Counts
  // what happened.
  template <typename Parse>
  Exchange request(std::string_view command, std::chrono::milliseconds timeout, Parse&& parse);
  // One attempt: flush input, send `wire`, read the reply. count_timeout: a silence counts in
  // counters().timeouts (not where silence is one of the expected answers).
  Exchange attempt(std::string_view wire, std::chrono::milliseconds timeout, bool count_timeout = true);
  // Lines until one carries a valid CRC (skipping lines of garbage) or the deadline.
  Exchange read_reply(SteadyClock::time_point deadline, bool count_timeout = true);

  // Start-up steps (start() and every re-initialisation); each throws DeviceError naming the
  // step and the device's answer.
  void bring_up();
  void find_device();      // ends with the device initialised, the line at the rate it answered
  void initialise_here();  // INIT: at the line's rate, with a reset if it fails
  void expect_okay(std::string_view command, std::chrono::milliseconds timeout);
  Exchange init();
  Exchange break_and_wait();  // serial break, then the RESET reply at 9600
  void reset_device(const std::string& init_answer);
  ndi::PortHandleList phsr(int which);
  // The device's answer in words, e.g. "replied ERROR0C (invalid in current mode)".
  static std::string describe(const Exchange& ex, std::chrono::milliseconds timeout);
  [[noreturn]] static void fail_step(std::string_view command, const Exchange& ex, std::chrono::milliseconds timeout);

  void run() noexcept;
  bool recover();  // bring_up() with backoff until it works; false if stop() came first
  bool poll_once();
  void publish(const ndi::TxReply& reply, SteadyClock::time_point received) noexcept;

  NdiConfig config_;
  SerialPort port_;
  // Asked at every rate: any answer, an error included, says the device listens there.
  static constexpr const char* kProbeCommand = "VER:4";

  std::vector<int> handles_;  // tool i -> port handle; written under handles_mutex_ (read by tool_handles())
  mutable std::mutex handles_mutex_;

  std::thread thread_;
  StopSignal stop_;

  rt::TripleBuffer<TrackerFrame> frames_;
  std::uint64_t sequence_ = 0;  // I/O thread only; counts from construction, across restarts
  std::uint16_t last_system_status_ = 0;
  ndi::TxReply tx_{};  // the I/O thread's parse target (large: kept off the stack)
  std::string line_;   // the I/O thread's read buffer, reused
};

}  // namespace softarm::hardware
