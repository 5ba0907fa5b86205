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

constexpr int kWaitSlice_ms = 10;  // longest wait before the thread looks at its flags

std::int64_t to_ns(SteadyClock::time_point t) noexcept {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(t.time_since_epoch()).count();
}

int big_endian16(const std::uint8_t* bytes) noexcept { return (bytes[0] << 8) | bytes[1]; }

}  // namespace

ModbusEmulator::ModbusEmulator(ModbusEmulatorConfig config, WriteCallback on_write)
    : config_(config), on_write_(std::move(on_write)) {
  const int n = config_.registers;
  if (n < 1 || config_.first_register < 0 || config_.first_register + n > 0x10000) {
    throw std::invalid_argument("modbus emulator: outputs must lie in 0..65535");
  }
  if (config_.port < 0 || config_.port > 0xFFFF) throw std::invalid_argument("modbus emulator: port must be 0..65535");
  holding_start_ = config_.first_register;
  int holding_end = config_.first_register + n;
  if (config_.readback != ReadbackRegisters::kNone) {
    const int base = config_.readback_base;
    if (base < 0 || base + n > 0x10000) throw std::invalid_argument("modbus emulator: read-back must lie in 0..65535");
    if (config_.readback == ReadbackRegisters::kHolding) {
      if (base < holding_end && config_.first_register < base + n) {
        throw std::invalid_argument("modbus emulator: read-back overlaps the outputs");
      }
      holding_start_ = std::min(holding_start_, base);
      holding_end = std::max(holding_end, base + n);
    } else {
      input_start_ = base;
      input_count_ = n;
    }
    lagged_.assign(static_cast<std::size_t>(n), 0.0);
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
                                              static_cast<unsigned>(input_start_),
                                              static_cast<unsigned>(input_count_));
  if (mapping_ == nullptr) {
    stop();
    throw std::runtime_error("modbus emulator: cannot allocate the register mapping");
  }
  lag_time_ = SteadyClock::now();
  stop_.store(false);
  thread_ = std::thread([this] { run(); });
}

void ModbusEmulator::stop() noexcept {
  stop_.store(true);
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

void ModbusEmulator::stall_for(std::chrono::milliseconds duration) noexcept {
  stall_until_ns_.store(to_ns(SteadyClock::now() + duration));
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
  // libmodbus's mapping is one holding block from the outputs to the read-back registers, gap
  // included: only the outputs take writes, only they and the read-back can be read.
  const auto inside = [&](int start, int size) { return count >= 1 && address >= start && address + count <= start + size; };
  const bool outputs = inside(config_.first_register, config_.registers);
  const bool readback = inside(config_.readback_base, config_.registers);
  switch (function) {
    case MODBUS_FC_READ_HOLDING_REGISTERS: return outputs || (config_.readback == ReadbackRegisters::kHolding && readback);
    case MODBUS_FC_READ_INPUT_REGISTERS: return config_.readback == ReadbackRegisters::kInput && readback;
    default: return outputs;
  }
}

bool ModbusEmulator::pause(std::chrono::milliseconds duration) const {
  const auto until = SteadyClock::now() + duration;
  while (SteadyClock::now() < until) {
    if (stop_.load()) return false;
    const auto left = std::chrono::ceil<std::chrono::milliseconds>(until - SteadyClock::now());
    std::this_thread::sleep_for(std::min(left, std::chrono::milliseconds(kWaitSlice_ms)));
  }
  return !stop_.load();
}

void ModbusEmulator::close_client() noexcept {
  if (client_fd_ >= 0 && ctx_ != nullptr) modbus_close(ctx_);  // ctx_'s socket is the client's
  client_fd_ = -1;
  client_open_.store(false);
}

void ModbusEmulator::run() {
  std::vector<std::uint8_t> query(MODBUS_TCP_MAX_ADU_LENGTH);
  while (!stop_.load()) {
    if (client_fd_ < 0) {
      pollfd entry{listen_fd_, POLLIN, 0};
      if (::poll(&entry, 1, kWaitSlice_ms) <= 0) continue;
      client_fd_ = modbus_tcp_accept(ctx_, &listen_fd_);
      if (client_fd_ < 0) continue;
      client_open_.store(true);
      drop_.store(false);
      connections_.fetch_add(1);
      continue;
    }
    if (drop_.exchange(false)) {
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
  if (to_ns(SteadyClock::now()) < stall_until_ns_.load()) {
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
  if ((write_many || write_one || read) && !valid) exceptions_.fetch_add(1);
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
    }
  }
  if (write && on_write_) on_write_(address, written);
  if (rc == -1) close_client();
}

}  // namespace softarm::hardware
