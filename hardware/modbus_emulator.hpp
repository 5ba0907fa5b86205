// An in-process Modbus TCP server standing in for an analog-output module (SPEC §8), built on
// libmodbus's own server side (modbus_tcp_listen / modbus_receive / modbus_reply): output
// holding registers, optional read-back registers that mirror them (through a first-order lag
// if configured), a callback on every write, counters, and faults. Listens on 127.0.0.1 only,
// one client at a time; after it leaves (or drop_connection()) the next one is accepted. A read
// or write outside the configured registers (a gap between two blocks included) is refused with
// illegal data address.
//
// Module watchdog (if watchdog_register is set), as analog-output modules have one: a client
// writes a count n > 0 to watchdog_register to arm it (0 disarms). From then on, when no write
// has reached the output registers for n * watchdog_unit_ms, the outputs take the safe values
// (the registers from safe_values_register, 0 without them), the write callback sees them, and
// they stay until the next write to the outputs. Only writes to the outputs feed it: a client
// that only reads (a test watching the registers) does not keep the chambers pressurised.
//
// All public calls are thread-safe. The write callback runs on the emulator's thread.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <mutex>
#include <span>
#include <thread>
#include <vector>

#include "hardware/drivers.hpp"
#include "hardware/emulator_link.hpp"
#include "hardware/modbus_output.hpp"

struct _modbus_mapping_t;  // libmodbus's modbus_mapping_t

namespace softarm::hardware {

struct ModbusEmulatorConfig {
  int port = 0;            // TCP port on 127.0.0.1; 0: any free port
  int first_register = 0;  // outputs: holding [first, first + registers)
  int registers = 8;
  ReadbackRegisters readback = ReadbackRegisters::kNone;
  int readback_base = 0x200;              // readback_base + i mirrors first_register + i
  double readback_time_constant_s = 0.0;  // lag of the mirror; 0: the value written
  int watchdog_register = -1;             // holding register arming the watchdog; -1: none
  int watchdog_unit_ms = 1;               // one count of it
  int safe_values_register = -1;          // [registers] safe values; -1: 0 on a trip
};

class ModbusEmulator {
 public:
  // `first_address` is the request's first register; `values` what it wrote.
  using WriteCallback = std::function<void(int first_address, std::span<const std::uint16_t> values)>;

  // Throws std::invalid_argument if the register ranges do not fit 0..65535 or overlap, the
  // watchdog's unit is not positive, or the port is not 0..65535.
  explicit ModbusEmulator(ModbusEmulatorConfig config = {}, WriteCallback on_write = {});
  ~ModbusEmulator();
  ModbusEmulator(const ModbusEmulator&) = delete;
  ModbusEmulator& operator=(const ModbusEmulator&) = delete;

  // Listens on 127.0.0.1 at config.port (0: an ephemeral one) and starts serving. Throws
  // std::runtime_error (e.g. the port is taken).
  void start();
  void stop() noexcept;
  int port() const noexcept { return port_; }  // the port listened at (valid after start())

  // The output registers now, [registers] from first_register.
  std::vector<std::uint16_t> outputs() const;
  std::uint16_t output(int address) const;            // 0 outside the outputs
  std::uint16_t holding_register(int address) const;  // any holding register; 0 outside them

  // Fault injection.
  void drop_connection() noexcept { link_.drop_connection(); }
  // Read requests for `duration` and answer none (the client's requests time out).
  void stall_for(std::chrono::milliseconds duration) noexcept { link_.stall_for(duration); }
  // Wait this long before every reply.
  void set_reply_delay(std::chrono::milliseconds delay) noexcept { reply_delay_ms_.store(delay.count()); }
  // Answer the next `count` requests (count < 0: every one until cleared) with the exception
  // `code` (MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS, MODBUS_EXCEPTION_SLAVE_OR_SERVER_FAILURE, ...).
  void set_exception(int code, int count = -1) noexcept;
  void clear_exception() noexcept { exception_count_.store(0); }

  // Counters, monotonic (last_* excepted).
  std::uint64_t connections() const noexcept { return link_.connections(); }
  std::uint64_t write_requests() const noexcept { return write_requests_.load(); }  // applied writes
  std::uint64_t values_written() const noexcept { return values_written_.load(); }  // registers in them
  int last_write_first() const noexcept { return last_write_first_.load(); }
  int last_write_count() const noexcept { return last_write_count_.load(); }
  std::uint64_t read_requests() const noexcept { return read_requests_.load(); }
  std::uint64_t exceptions_sent() const noexcept { return exceptions_.load(); }  // injected or not
  std::uint64_t ignored_requests() const noexcept { return ignored_.load(); }    // during a stall
  int last_unit_id() const noexcept { return last_unit_.load(); }
  bool connected() const noexcept { return link_.connected(); }
  // The module watchdog: its timeout as armed (0: not armed), and how often it set the safe values.
  std::chrono::milliseconds watchdog_timeout() const noexcept { return std::chrono::milliseconds(watchdog_ms_.load()); }
  std::uint64_t watchdog_trips() const noexcept { return watchdog_trips_.load(); }

 private:
  void run();
  void serve(const std::uint8_t* query, int length);
  void close_client() noexcept;
  void advance_readback(SteadyClock::time_point now);  // caller holds mutex_
  void check_watchdog(SteadyClock::time_point now);    // trips it if due (emulator thread)
  bool in_mapping(int function, int address, int count) const noexcept;
  bool pause(std::chrono::milliseconds duration) const;  // false if stop() came first

  ModbusEmulatorConfig config_;
  WriteCallback on_write_;
  int holding_start_ = 0;  // the mapping's holding block
  int holding_count_ = 0;
  int input_start_ = 0;  // and its input block
  int input_count_ = 0;
  struct Block {
    int first = 0;
    int count = 0;
  };
  std::vector<Block> holding_blocks_;  // the holding registers that exist (outputs first)

  _modbus* ctx_ = nullptr;
  _modbus_mapping_t* mapping_ = nullptr;  // guarded by mutex_ while running
  int listen_fd_ = -1;
  int client_fd_ = -1;  // emulator thread only
  int port_ = 0;

  mutable std::mutex mutex_;
  std::vector<double> lagged_;  // [registers] read-back state
  SteadyClock::time_point lag_time_{};
  SteadyClock::time_point last_output_write_{};  // feeds the watchdog
  bool watchdog_tripped_ = false;                // safe values applied, no write since

  std::thread thread_;
  EmulatorLink link_;
  std::atomic<std::int64_t> reply_delay_ms_{0};
  std::atomic<int> exception_code_{0};
  std::atomic<int> exception_count_{0};

  std::atomic<std::uint64_t> write_requests_{0};
  std::atomic<std::uint64_t> values_written_{0};
  std::atomic<int> last_write_first_{-1};
  std::atomic<int> last_write_count_{0};
  std::atomic<std::uint64_t> read_requests_{0};
  std::atomic<std::uint64_t> exceptions_{0};
  std::atomic<std::uint64_t> ignored_{0};
  std::atomic<int> last_unit_{-1};
  std::atomic<std::int64_t> watchdog_ms_{0};
  std::atomic<std::uint64_t> watchdog_trips_{0};
};

}  // namespace softarm::hardware
