// Pressure outputs over Modbus TCP (SPEC §8): analog-output modules (ADAM-6224, WAGO 750-559)
// whose holding registers set the chamber regulators (HARDWARE.md "Pressure outputs").
//
// Each channel maps one (fma, chamber) to one holding register with its own scaling,
//   raw = raw_min + (p - p_min)/(p_max - p_min) * (raw_max - raw_min),
// clamped to the raw range and rounded. Every write_period the I/O thread writes all channels in
// ONE function-16 request over the contiguous span [first, last] of the configured addresses.
// Assumption: every register inside the span belongs to this driver; a register no channel uses
// is written with gap_value (0 unless configured). The span holds at most 123 registers.
//
// "Zero" is 0 kPa (clamped into the channel's pressure range, i.e. raw_min when p_min = 0): the
// regulators vent. Outputs are zero before the first set(), after vent() until the next set(),
// when set() has not been called for `watchdog`, for a non-finite pressure (that channel), and
// on stop(). start() writes zeros before returning.
//
// Read-back (optional): after each write one read (function 3 or 4) of `span` registers from
// readback_base, scaled back to kPa; without it readback() gives the values last written.
//
// Errors (libmodbus: -1 and errno): a Modbus exception reply counts device_errors and keeps the
// connection; a response timeout counts timeouts; a timeout or any link or protocol error closes
// the connection and reconnects: at once if the link had carried a write since it was made, then
// with exponential backoff. Health is kRecovering from an error to the next successful write.
// Only a sustained loss is a failure: failed() holds once no write has succeeded for
// fault_after (one late reply, or a link dropped and made again, is not one).
//
// Module watchdog (optional): start() writes the module's safe values (each channel's 0 kPa,
// gap_value in a gap) to safe_values_register and the timeout to timeout_register before its
// first write, so the module itself sets its outputs to them when writes stop for that long:
// after a crash of the server, which no watchdog in this process survives. After a reconnect it
// writes them again (the module may have power-cycled), after the first write of pressures.
#pragma once

#include <array>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "hardware/drivers.hpp"
#include "rt/handoff.hpp"

struct _modbus;  // libmodbus's modbus_t  NOLINT(bugprone-reserved-identifier): its name, not ours

namespace softarm::hardware {

enum class ReadbackRegisters : std::uint8_t {
  kNone,     // no read-back: readback() gives the values written
  kHolding,  // function 3 (read holding registers)
  kInput,    // function 4 (read input registers)
};

struct ModbusChannel {
  int fma = 0;         // 0-based FMA
  int chamber = 0;     // 0-based chamber of that FMA
  int address = 0;     // holding register, protocol address (0-based)
  int raw_min = 0;     // register value at p_min_kpa (ADAM-6224: GUESS 12-bit 0..4095)
  int raw_max = 4095;  // register value at p_max_kpa; below raw_min for an inverted signal
  double p_min_kpa = 0.0;
  double p_max_kpa = 100.0;
};

// The output module's own communication watchdog (register addresses are the module's, from its
// manual; the ones softarm emulate uses are in the README).
struct ModbusModuleWatchdog {
  int timeout_register = 0;                // holding register that takes the timeout
  std::chrono::milliseconds timeout{200};  // no write this long: the module sets its safe values
  int timeout_unit_ms = 1;                 // what one count of that register is (e.g. 100 ms)
  int safe_values_register = -1;           // first of span() registers for the safe values; -1: none
                                           // (the module's own fault values, usually 0)
};

struct ModbusConfig {
  std::string host = "127.0.0.1";  // name or address
  int port = 502;
  int unit_id = 1;                      // Modbus unit identifier, 0..247 or 255
  std::vector<ModbusChannel> channels;  // [1..kMaxFmas*kChambers], distinct addresses
  std::uint16_t gap_value = 0;          // span registers no channel uses
  std::chrono::milliseconds write_period{10};
  std::chrono::milliseconds response_timeout{50};  // per request; libmodbus bounds connect() by it too
  ReadbackRegisters readback = ReadbackRegisters::kNone;
  int readback_base = 0x200;                  // read-back of register first + i (WAGO: GUESS)
  std::chrono::milliseconds watchdog{200};    // no set() this long -> zeros
  std::chrono::milliseconds backoff_min{50};  // wait before a reconnect, doubled per failure
  std::chrono::milliseconds backoff_max{2000};
  std::chrono::milliseconds fault_after{250};  // no successful write this long: failed()
  std::optional<ModbusModuleWatchdog> module_watchdog;
};

// The register value for `kpa` on `channel` (formula above; non-finite -> 0 kPa).
std::uint16_t raw_from_kpa(const ModbusChannel& channel, double kpa) noexcept;
// The pressure a register value stands for on `channel` (the inverse, not clamped).
double kpa_from_raw(const ModbusChannel& channel, std::uint16_t raw) noexcept;
// Throws DeviceError ("modbus: ...") unless every channel names a chamber of the first `fmas`
// FMAs, once, at its own address in 0..65535, with a raw range in 0..65535 and p_max > p_min.
void check_channels(const std::vector<ModbusChannel>& channels, int fmas);
// The count the module's timeout register takes: the timeout in its units, rounded up.
int watchdog_count(const ModbusModuleWatchdog& watchdog) noexcept;

class ModbusOutput final : public PressureOutput {
 public:
  // Throws DeviceError if the configuration is unusable (no channels, an (fma, chamber) out of
  // range or repeated, repeated addresses, a span over 123 registers, raw_min == raw_max, raw
  // outside 0..65535, p_max <= p_min, non-positive periods, fault_after not above
  // response_timeout and write_period, a module watchdog whose registers overlap the outputs or
  // fall outside 0..65535, whose count does not fit a register, or whose timeout is not above
  // twice write_period).
  explicit ModbusOutput(ModbusConfig config);
  ~ModbusOutput() override;

  // Not real-time: connect (within response_timeout), write zeros, start the I/O thread. Throws
  // DeviceError with host:port and libmodbus's error text. No-op while running.
  void start() override;
  // Not real-time: zeros (best effort: one write, one reconnect if the link was down), join,
  // disconnect. Earlier set() calls are void after a restart.
  void stop() noexcept override;

  // Real-time (atomics and a triple buffer): applied by the next write, within write_period.
  // One caller (the control loop): the triple buffer has a single writer.
  void set(const ChamberPressures& kpa) noexcept override;
  // Real-time, callable from any thread: zeros from the next write until the next set().
  void vent() noexcept override;
  // Real-time; one caller at a time.
  bool readback(ChamberPressures& out) noexcept override;
  // Real-time, any thread: no write has succeeded for fault_after.
  bool failed(SteadyClock::time_point now) const noexcept override;
  std::string name() const override { return "modbus"; }

  // Real-time: how often the watchdog zeroed the outputs because set() stopped.
  std::uint64_t watchdog_trips() const noexcept { return watchdog_trips_.load(std::memory_order_relaxed); }
  int first_address() const noexcept { return first_; }
  int span() const noexcept { return span_; }  // registers per write request

 private:
  struct Command {
    ChamberPressures kpa{};
    std::uint64_t sequence = 0;  // 0: nothing set yet
  };
  struct Readback {
    ChamberPressures kpa{};
    bool valid = false;
  };

  void run();
  void fill_registers(SteadyClock::time_point now) noexcept;  // raw_ from the newest command
  void fill_zeros() noexcept;
  bool write_cycle();              // false: the link was closed
  int write_registers() noexcept;  // libmodbus rc; errno set on -1
  int read_back() noexcept;        // read back (or take the written values) and publish; -1 + errno
  void handle_error(int error, const std::string& what);
  void publish_readback(const std::vector<std::uint16_t>& raw) noexcept;
  // The module watchdog's safe values and timeout; libmodbus rc (-1 + errno), `what` the step.
  int configure_module_watchdog(std::string& what);
  bool connect();
  void disconnect() noexcept;
  std::string endpoint() const;

  ModbusConfig config_;
  int first_ = 0;  // lowest configured address
  int span_ = 0;   // registers from first_ to the highest configured address
  std::chrono::nanoseconds watchdog_{};

  std::atomic<std::uint64_t> watchdog_trips_{0};

  // Control side -> I/O thread.
  rt::TripleBuffer<Command> commands_;
  std::uint64_t set_sequence_ = 0;                // set()'s caller only
  std::atomic<std::uint64_t> sets_{0};            // sequence of the newest set()
  std::atomic<std::uint64_t> vented_through_{0};  // commands up to this sequence are void
  std::atomic<std::int64_t> last_set_ns_{0};      // steady clock, for the watchdog
  // I/O thread -> any thread.
  std::atomic<std::int64_t> last_write_ns_{0};  // steady clock, the last successful write
  // I/O thread -> control side.
  rt::TripleBuffer<Readback> readbacks_;

  // I/O thread (and start()/stop() around it).
  _modbus* ctx_ = nullptr;
  bool connected_ = false;
  bool watchdog_active_ = false;
  bool retry_ = false;               // the previous attempt failed
  bool link_worked_ = false;         // this connection carried a write
  bool configure_pending_ = false;   // the module watchdog, after the next write
  std::vector<std::uint16_t> safe_;  // [span_] each register's vent value (fill_zeros)
  std::vector<std::uint16_t> raw_;   // [span_] the registers to write
  std::vector<std::uint16_t> read_;  // [span_] read-back
  std::vector<int> slot_of_;         // [span_] channel index per register, -1 for a gap

  std::thread thread_;
  StopSignal stop_;
};

}  // namespace softarm::hardware
