#include "hardware/modbus_emulator.hpp"

#include <modbus.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <stdexcept>
#include <string>
#include <system_error>
#include <utility>

namespace softarm::hardware {
namespace {

constexpr int kWaitSlice_ms = EmulatorLink::kWaitSlice_ms;

int big_endian16(const std::uint8_t* bytes) noexcept { return (bytes[0] << 8) | bytes[1]; }

}  // namespace

ModbusEmulator::ModbusEmulator(ModbusEmulatorConfig config, WriteCallback on_write)
    : config_(config), on_write_(std::move(on_write)) {
  const int n = config_.registers;
  if (n < 1 || config_.first_register < 0 || config_.first_register + n > 0x10000) {
    throw std::invalid_argument("modbus emulator: outputs must lie in 0..65535");
  }
  if (config_.port < 0 || config_.port > 0xFFFF) throw std::invalid_argument("modbus emulator: port must be 0..65535");
  holding_blocks_.push_back({config_.first_register, n});
  const auto add_block = [&](int first, int count, const char* what) {
    if (first < 0 || first + count > 0x10000)
      throw std::invalid_argument(std::string("modbus emulator: ") + what + " must lie in 0..65535");
    for (const Block& b : holding_blocks_)
      if (first < b.first + b.count && b.first < first + count)
        throw std::invalid_argument(std::string("modbus emulator: ") + what + " overlaps other registers");
    holding_blocks_.push_back({first, count});
  };
  if (config_.readback != ReadbackRegisters::kNone) {
    const int base = config_.readback_base;
    if (base < 0 || base + n > 0x10000) throw std::invalid_argument("modbus emulator: read-back must lie in 0..65535");
    if (config_.readback == ReadbackRegisters::kHolding) {
      if (base < config_.first_register + n && config_.first_register < base + n) {
        throw std::invalid_argument("modbus emulator: read-back overlaps the outputs");
      }
      add_block(base, n, "the read-back");
    } else {
      input_start_ = base;
      input_count_ = n;
    }
    lagged_.assign(static_cast<std::size_t>(n), 0.0);
  }
  if (config_.watchdog_register >= 0) {
    add_block(config_.watchdog_register, 1, "the watchdog register");
    if (config_.watchdog_unit_ms < 1) throw std::invalid_argument("modbus emulator: watchdog_unit_ms must be >= 1");
  }
  if (config_.safe_values_register >= 0) add_block(config_.safe_values_register, n, "the safe values");
  holding_start_ = config_.first_register;
  int holding_end = config_.first_register + n;
  for (const Block& b : holding_blocks_) {
    holding_start_ = std::min(holding_start_, b.first);
    holding_end = std::max(holding_end, b.first + b.count);
  }
  holding_count_ = holding_end - holding_start_;
  if (!(config_.readback_time_constant_s >= 0.0)) {
    throw std::invalid_argument("modbus emulator: readback_time_constant_s must be >= 0");
  }
}

ModbusEmulator::~ModbusEmulator() { stop(); }

void ModbusEmulator::start() {
  if (thread_.joinable()) return;
  ctx_ = modbus_new_tcp("127.0.0.1", config_.port);
  if (ctx_ == nullptr) throw std::runtime_error(std::string("modbus emulator: ") + modbus_strerror(errno));
  listen_fd_ = modbus_tcp_listen(ctx_, 2);
  sockaddr_in address{};
  socklen_t length = sizeof(address);
  if (listen_fd_ < 0 || ::getsockname(listen_fd_, reinterpret_cast<sockaddr*>(&address), &length) != 0) {
    const int error = errno;
    if (listen_fd_ >= 0) ::close(listen_fd_);
    listen_fd_ = -1;
    modbus_free(ctx_);
    ctx_ = nullptr;
    throw std::runtime_error("modbus emulator: listen on 127.0.0.1:" + std::to_string(config_.port) + ": " +
                             modbus_strerror(error));
  }
  port_ = ntohs(address.sin_port);
  mapping_ = modbus_mapping_new_start_address(0, 0, 0, 0, static_cast<unsigned>(holding_start_),
                                              static_cast<unsigned>(holding_count_),
                                              static_cast<unsigned>(input_start_), static_cast<unsigned>(input_count_));
  if (mapping_ == nullptr) {
    stop();
    throw std::runtime_error("modbus emulator: cannot allocate the register mapping");
  }
  lag_time_ = SteadyClock::now();
  link_.clear_stop();
  thread_ = std::thread([this] { run(); });
}

void ModbusEmulator::stop() noexcept {
  link_.request_stop();
  if (thread_.joinable()) thread_.join();
  close_client();
  if (listen_fd_ >= 0) ::close(listen_fd_);
  listen_fd_ = -1;
  if (ctx_ != nullptr) modbus_free(ctx_);
  ctx_ = nullptr;
  std::lock_guard lock(mutex_);
  if (mapping_ != nullptr) modbus_mapping_free(mapping_);
  mapping_ = nullptr;
}

std::vector<std::uint16_t> ModbusEmulator::outputs() const {
  std::lock_guard lock(mutex_);
  std::vector<std::uint16_t> values(static_cast<std::size_t>(config_.registers), 0);
  if (mapping_ == nullptr) return values;
  const std::uint16_t* first = mapping_->tab_registers + (config_.first_register - holding_start_);
  std::copy(first, first + config_.registers, values.begin());
  return values;
}

std::uint16_t ModbusEmulator::output(int address) const {
  const int i = address - config_.first_register;
  if (i < 0 || i >= config_.registers) return 0;
  return outputs()[static_cast<std::size_t>(i)];
}

std::uint16_t ModbusEmulator::holding_register(int address) const {
  std::lock_guard lock(mutex_);
  if (mapping_ == nullptr || !in_mapping(MODBUS_FC_READ_HOLDING_REGISTERS, address, 1)) return 0;
  return mapping_->tab_registers[address - holding_start_];
}

void ModbusEmulator::set_exception(int code, int count) noexcept {
  exception_code_.store(code);
  exception_count_.store(count);
}

void ModbusEmulator::advance_readback(SteadyClock::time_point now) {
  if (config_.readback == ReadbackRegisters::kNone || mapping_ == nullptr) return;
  const double dt_s = std::chrono::duration<double>(now - lag_time_).count();
  lag_time_ = now;
  const double tau = config_.readback_time_constant_s;
  // Exact discretisation of a first-order lag over dt.
  const double gain = tau > 0.0 ? -std::expm1(-std::max(dt_s, 0.0) / tau) : 1.0;
  const std::uint16_t* out = mapping_->tab_registers + (config_.first_register - holding_start_);
  std::uint16_t* back = config_.readback == ReadbackRegisters::kHolding
                            ? mapping_->tab_registers + (config_.readback_base - holding_start_)
                            : mapping_->tab_input_registers;
  for (std::size_t i = 0; i < lagged_.size(); ++i) {
    lagged_[i] += gain * (out[i] - lagged_[i]);
    back[i] = static_cast<std::uint16_t>(std::lround(std::clamp(lagged_[i], 0.0, 65535.0)));
  }
}

bool ModbusEmulator::in_mapping(int function, int address, int count) const noexcept {
  // libmodbus's mapping is one holding block over every register the module has, gaps included:
  // only the blocks are registers. Reads take any of them (the input block for FC4); writes take
  // the outputs and the watchdog's registers, never the read-back (the module's measurement).
  if (count < 1) return false;
  const auto inside = [&](int first, int size) { return address >= first && address + count <= first + size; };
  if (function == MODBUS_FC_READ_INPUT_REGISTERS) return input_count_ > 0 && inside(input_start_, input_count_);
  if (function != MODBUS_FC_READ_HOLDING_REGISTERS && config_.readback == ReadbackRegisters::kHolding &&
      inside(config_.readback_base, config_.registers))
    return false;
  for (const Block& b : holding_blocks_)
    if (inside(b.first, b.count)) return true;
  return false;
}

void ModbusEmulator::check_watchdog(SteadyClock::time_point now) {
  const std::int64_t timeout_ms = watchdog_ms_.load();
  if (timeout_ms <= 0) return;
  std::vector<std::uint16_t> safe;
  {
    std::lock_guard lock(mutex_);
    if (watchdog_tripped_ || mapping_ == nullptr || now - last_output_write_ < std::chrono::milliseconds(timeout_ms))
      return;
    std::uint16_t* out = mapping_->tab_registers + (config_.first_register - holding_start_);
    for (int i = 0; i < config_.registers; ++i) {
      out[i] = config_.safe_values_register >= 0
                   ? mapping_->tab_registers[config_.safe_values_register - holding_start_ + i]
                   : std::uint16_t{0};
    }
    watchdog_tripped_ = true;
    safe.assign(out, out + config_.registers);
  }
  watchdog_trips_.fetch_add(1);
  if (on_write_) on_write_(config_.first_register, safe);
}

bool ModbusEmulator::pause(std::chrono::milliseconds duration) const {
  const auto until = SteadyClock::now() + duration;
  while (SteadyClock::now() < until) {
    if (link_.stopping()) return false;
    const auto left = std::chrono::ceil<std::chrono::milliseconds>(until - SteadyClock::now());
    std::this_thread::sleep_for(std::min(left, std::chrono::milliseconds(kWaitSlice_ms)));
  }
  return !link_.stopping();
}

void ModbusEmulator::close_client() noexcept {
  if (client_fd_ >= 0 && ctx_ != nullptr) modbus_close(ctx_);  // ctx_'s socket is the client's
  client_fd_ = -1;
  link_.client_closed();
}

void ModbusEmulator::run() {
  std::vector<std::uint8_t> query(MODBUS_TCP_MAX_ADU_LENGTH);
  while (!link_.stopping()) {
    check_watchdog(SteadyClock::now());  // within a wait slice of its time, client or none
    if (client_fd_ < 0) {
      client_fd_ = link_.accept_client(listen_fd_, [this] { return modbus_tcp_accept(ctx_, &listen_fd_); });
      continue;
    }
    if (link_.take_drop()) {
      close_client();
      continue;
    }
    {
      std::lock_guard lock(mutex_);
      advance_readback(SteadyClock::now());
    }
    // modbus_receive() blocks until a request arrives: wait here so stop() and faults are seen.
    pollfd entry{client_fd_, POLLIN, 0};
    if (::poll(&entry, 1, kWaitSlice_ms) <= 0) continue;
    const int length = modbus_receive(ctx_, query.data());
    if (length < 0) {  // ECONNRESET: the client left (or sent garbage)
      close_client();
      continue;
    }
    if (length > 0) serve(query.data(), length);
  }
}

void ModbusEmulator::serve(const std::uint8_t* query, int length) {
  const int header = modbus_get_header_length(ctx_);  // MBAP: 7 bytes, the unit id last
  if (length < header + 1) return;
  last_unit_.store(query[header - 1]);
  if (link_.stalled()) {
    ignored_.fetch_add(1);
    return;
  }
  if (const auto delay = std::chrono::milliseconds(reply_delay_ms_.load()); delay.count() > 0 && !pause(delay)) {
    return;
  }
  int pending = exception_count_.load();
  while (pending != 0 && !exception_count_.compare_exchange_weak(pending, pending > 0 ? pending - 1 : pending)) {
  }
  // Counters move before the reply goes out: a client that has its answer sees them.
  if (pending != 0) {
    exceptions_.fetch_add(1);
    if (modbus_reply_exception(ctx_, query, static_cast<unsigned>(exception_code_.load())) == -1) close_client();
    return;
  }

  const int function = query[header];
  const bool write_many = function == MODBUS_FC_WRITE_MULTIPLE_REGISTERS;
  const bool write_one = function == MODBUS_FC_WRITE_SINGLE_REGISTER;
  const bool read = function == MODBUS_FC_READ_HOLDING_REGISTERS || function == MODBUS_FC_READ_INPUT_REGISTERS;
  const int address = length >= header + 3 ? big_endian16(query + header + 1) : -1;
  const int count = write_one ? 1 : (length >= header + 5 ? big_endian16(query + header + 3) : 0);
  const bool valid = in_mapping(function, address, count);
  const bool write = (write_many || write_one) && valid;
  if ((write_many || write_one || read) && !valid) {
    // Inside the mapping's span but in no block (a gap) is no register either.
    exceptions_.fetch_add(1);
    if (modbus_reply_exception(ctx_, query, MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS) == -1) close_client();
    return;
  }
  if (read && valid) read_requests_.fetch_add(1);
  if (write) {
    last_write_first_.store(address);
    last_write_count_.store(count);
    values_written_.fetch_add(static_cast<std::uint64_t>(count));
    write_requests_.fetch_add(1);
  }
  std::vector<std::uint16_t> written;
  int rc = 0;
  {
    std::lock_guard lock(mutex_);
    advance_readback(SteadyClock::now());
    // Applies a write to the mapping before answering. Registers the module does not have
    // (and, for a write, anything but the outputs) answer illegal data address.
    rc = (write_many || write_one || read) && !valid
             ? modbus_reply_exception(ctx_, query, MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS)
             : modbus_reply(ctx_, query, length, mapping_);
    if (write) {
      const std::uint16_t* first = mapping_->tab_registers + (address - holding_start_);
      written.assign(first, first + count);
      const auto now = SteadyClock::now();
      if (address < config_.first_register + config_.registers && config_.first_register < address + count) {
        last_output_write_ = now;
        watchdog_tripped_ = false;
      }
      if (address == config_.watchdog_register && config_.watchdog_register >= 0) {
        watchdog_ms_.store(static_cast<std::int64_t>(written[0]) * config_.watchdog_unit_ms);
        last_output_write_ = now;  // armed now: the time runs from here
        watchdog_tripped_ = false;
      }
    }
  }
  if (write && on_write_) on_write_(address, written);
  if (rc == -1) close_client();
}

}  // namespace softarm::hardware
