#include "hardware/modbus_output.hpp"

#include <modbus.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <set>
#include <utility>

namespace softarm::hardware {
namespace {

std::int64_t to_ns(SteadyClock::time_point t) noexcept {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(t.time_since_epoch()).count();
}

std::string range_text(int first, int count) {
  return std::to_string(first) + ".." + std::to_string(first + count - 1);
}

}  // namespace

std::uint16_t raw_from_kpa(const ModbusChannel& channel, double kpa) noexcept {
  const double p = std::isfinite(kpa) ? kpa : 0.0;
  const double raw = channel.raw_min + (p - channel.p_min_kpa) / (channel.p_max_kpa - channel.p_min_kpa) *
                                           (channel.raw_max - channel.raw_min);
  const double low = std::min(channel.raw_min, channel.raw_max);
  const double high = std::max(channel.raw_min, channel.raw_max);
  return static_cast<std::uint16_t>(std::lround(std::clamp(raw, low, high)));
}

double kpa_from_raw(const ModbusChannel& channel, std::uint16_t raw) noexcept {
  return channel.p_min_kpa + (raw - channel.raw_min) * (channel.p_max_kpa - channel.p_min_kpa) /
                                 static_cast<double>(channel.raw_max - channel.raw_min);
}

void check_channels(const std::vector<ModbusChannel>& channels, int fmas) {
  const auto fail = [](const std::string& what) { throw DeviceError("modbus: " + what); };
  if (channels.empty() || channels.size() > static_cast<std::size_t>(fmas) * control::kChambers) {
    fail("configure 1 to " + std::to_string(fmas * control::kChambers) + " channels");
  }
  std::set<int> addresses;
  std::set<std::pair<int, int>> chambers;
  for (const ModbusChannel& c : channels) {
    const std::string which = "channel (fma " + std::to_string(c.fma) + ", chamber " + std::to_string(c.chamber) + ")";
    if (c.fma < 0 || c.fma >= fmas || c.chamber < 0 || c.chamber >= control::kChambers) {
      fail(which + " is out of range");
    }
    if (!chambers.insert({c.fma, c.chamber}).second) fail(which + " is configured twice");
    if (c.address < 0 || c.address > 0xFFFF) fail(which + ": address must be 0..65535");
    if (!addresses.insert(c.address).second) fail("register " + std::to_string(c.address) + " is used twice");
    if (c.raw_min < 0 || c.raw_min > 0xFFFF || c.raw_max < 0 || c.raw_max > 0xFFFF || c.raw_min == c.raw_max) {
      fail(which + ": raw_min and raw_max must differ and lie in 0..65535");
    }
    if (!(c.p_max_kpa > c.p_min_kpa) || !std::isfinite(c.p_min_kpa) || !std::isfinite(c.p_max_kpa)) {
      fail(which + ": p_max_kpa must exceed p_min_kpa");
    }
  }
}

int watchdog_count(const ModbusModuleWatchdog& watchdog) noexcept {
  if (watchdog.timeout_unit_ms <= 0) return 0;
  const long long ms = watchdog.timeout.count();
  return static_cast<int>(std::min<long long>((ms + watchdog.timeout_unit_ms - 1) / watchdog.timeout_unit_ms, 0x10000));
}

ModbusOutput::ModbusOutput(ModbusConfig config) : config_(std::move(config)) {
  const auto fail = [](const std::string& what) { throw DeviceError("modbus: " + what); };
  const auto& channels = config_.channels;
  check_channels(channels, control::kMaxFmas);
  const auto [lowest, highest] = std::minmax_element(
      channels.begin(), channels.end(), [](const auto& a, const auto& b) { return a.address < b.address; });
  first_ = lowest->address;
  span_ = highest->address - first_ + 1;
  if (span_ > MODBUS_MAX_WRITE_REGISTERS) {
    fail("registers " + range_text(first_, span_) + " exceed one write request (" +
         std::to_string(MODBUS_MAX_WRITE_REGISTERS) + " registers)");
  }
  if (config_.readback != ReadbackRegisters::kNone &&
      (config_.readback_base < 0 || config_.readback_base + span_ - 1 > 0xFFFF)) {
    fail("read-back registers " + range_text(config_.readback_base, span_) + " are out of range");
  }
  if (config_.port < 1 || config_.port > 65535) fail("port must be 1..65535");
  if ((config_.unit_id < 0 || config_.unit_id > 247) && config_.unit_id != MODBUS_TCP_SLAVE) {
    fail("unit_id must be 0..247 or 255");
  }
  using std::chrono::milliseconds;
  if (config_.write_period <= milliseconds(0) || config_.response_timeout <= milliseconds(0) ||
      config_.watchdog <= milliseconds(0) || !Backoff::valid(config_.backoff_min, config_.backoff_max)) {
    fail("periods and timeouts must be > 0 and backoff_max >= backoff_min");
  }
  if (!(config_.fault_after > config_.response_timeout) || !(config_.fault_after > config_.write_period)) {
    fail("fault_after must be longer than response_timeout and write_period (one late reply is no fault)");
  }
  if (const auto& w = config_.module_watchdog) {
    const auto overlaps = [&](int first, int count) { return first < first_ + span_ && first_ < first + count; };
    if (w->timeout_register < 0 || w->timeout_register > 0xFFFF || overlaps(w->timeout_register, 1)) {
      fail("module watchdog: timeout_register must be in 0..65535, outside the outputs " + range_text(first_, span_));
    }
    if (w->timeout_unit_ms < 1) fail("module watchdog: timeout_unit_ms must be >= 1");
    if (!(w->timeout > 2 * config_.write_period))
      fail("module watchdog: timeout must be longer than twice write_period");
    if (watchdog_count(*w) > 0xFFFF) fail("module watchdog: the timeout does not fit its register in these units");
    if (w->safe_values_register >= 0 &&
        (w->safe_values_register + span_ - 1 > 0xFFFF || overlaps(w->safe_values_register, span_) ||
         (w->timeout_register >= w->safe_values_register && w->timeout_register < w->safe_values_register + span_))) {
      fail("module watchdog: safe values " + range_text(w->safe_values_register, span_) +
           " must lie in 0..65535, apart from the outputs and the timeout register");
    }
  }
  watchdog_ = config_.watchdog;
  raw_.assign(static_cast<std::size_t>(span_), config_.gap_value);
  read_.assign(static_cast<std::size_t>(span_), 0);
  slot_of_.assign(static_cast<std::size_t>(span_), -1);
  for (std::size_t i = 0; i < channels.size(); ++i) {
    slot_of_[static_cast<std::size_t>(channels[i].address - first_)] = static_cast<int>(i);
  }
  fill_zeros();
  safe_ = raw_;
}

ModbusOutput::~ModbusOutput() { stop(); }

std::string ModbusOutput::endpoint() const { return config_.host + ":" + std::to_string(config_.port); }

void ModbusOutput::start() {
  if (thread_.joinable()) return;
  const std::string prefix = "modbus " + endpoint() + ": ";
  ctx_ = modbus_new_tcp_pi(config_.host.c_str(), std::to_string(config_.port).c_str());
  if (ctx_ == nullptr) throw DeviceError(prefix + "cannot create a context: " + modbus_strerror(errno));
  const auto timeout_ms = static_cast<std::uint32_t>(config_.response_timeout.count());
  modbus_set_slave(ctx_, config_.unit_id);
  modbus_set_response_timeout(ctx_, timeout_ms / 1000, (timeout_ms % 1000) * 1000);
  modbus_set_byte_timeout(ctx_, timeout_ms / 1000, (timeout_ms % 1000) * 1000);
  const auto fail = [this](const std::string& text) {
    set_error(text);
    disconnect();
    modbus_free(ctx_);
    ctx_ = nullptr;
    throw DeviceError(text);
  };
  if (!connect()) fail(last_error());
  std::string step;
  if (configure_module_watchdog(step) == -1) fail(prefix + step + ": " + modbus_strerror(errno));
  fill_zeros();
  if (write_registers() == -1) {
    fail(prefix + "writing zeros to registers " + range_text(first_, span_) + ": " + modbus_strerror(errno));
  }
  counters_.frames.fetch_add(1, std::memory_order_relaxed);
  if (read_back() == -1) {
    fail(prefix + "reading back registers " + range_text(config_.readback_base, span_) + ": " + modbus_strerror(errno));
  }
  retry_ = false;
  link_worked_ = true;
  last_write_ns_.store(to_ns(SteadyClock::now()), std::memory_order_release);
  watchdog_active_ = false;
  set_health(DeviceHealth::kOk);
  stop_.reset();
  thread_ = std::thread([this] { run(); });
}

void ModbusOutput::stop() noexcept {
  // Commands given before stop() do not come back after a restart.
  vent();
  stop_.request();
  if (thread_.joinable()) thread_.join();
  if (ctx_ != nullptr) {
    disconnect();
    modbus_free(ctx_);
    ctx_ = nullptr;
  }
  set_health(DeviceHealth::kStopped);
}

void ModbusOutput::set(const ChamberPressures& kpa) noexcept {
  // The time goes first: the I/O thread that sees this command must not judge it by the
  // previous command's time (the watchdog would zero one cycle after a pause).
  last_set_ns_.store(to_ns(SteadyClock::now()), std::memory_order_release);
  Command& command = commands_.back();
  command.kpa = kpa;
  command.sequence = ++set_sequence_;
  commands_.publish();
  sets_.store(set_sequence_, std::memory_order_release);
}

void ModbusOutput::vent() noexcept {
  vented_through_.store(sets_.load(std::memory_order_acquire), std::memory_order_release);
}

bool ModbusOutput::readback(ChamberPressures& out) noexcept {
  const Readback& latest = readbacks_.read();
  if (!latest.valid) return false;
  out = latest.kpa;
  return true;
}

bool ModbusOutput::failed(SteadyClock::time_point now) const noexcept {
  return to_ns(now) - last_write_ns_.load(std::memory_order_acquire) >
         std::chrono::duration_cast<std::chrono::nanoseconds>(config_.fault_after).count();
}

int ModbusOutput::configure_module_watchdog(std::string& what) {
  if (!config_.module_watchdog) return 0;
  const ModbusModuleWatchdog& w = *config_.module_watchdog;
  // Safe values first: the timeout arms the watchdog, which must know what to set by then.
  if (w.safe_values_register >= 0) {
    what = "writing the module watchdog's safe values to registers " + range_text(w.safe_values_register, span_);
    if (modbus_write_registers(ctx_, w.safe_values_register, span_, safe_.data()) == -1) return -1;
  }
  const auto count = static_cast<std::uint16_t>(watchdog_count(w));
  what = "writing the module watchdog's timeout to register " + std::to_string(w.timeout_register);
  return modbus_write_registers(ctx_, w.timeout_register, 1, &count);
}

bool ModbusOutput::connect() {
  if (modbus_connect(ctx_) == 0) {
    connected_ = true;
    return true;
  }
  const int error = errno;
  // libmodbus leaves EINPROGRESS in errno when its connect() select() runs out of time.
  const std::string why = error == EINPROGRESS
                              ? "timed out after " + std::to_string(config_.response_timeout.count()) + " ms"
                              : modbus_strerror(error);
  set_error("modbus " + endpoint() + ": connect: " + why);
  return false;
}

void ModbusOutput::disconnect() noexcept {
  if (ctx_ != nullptr) modbus_close(ctx_);
  connected_ = false;
}

void ModbusOutput::fill_zeros() noexcept {
  for (std::size_t i = 0; i < raw_.size(); ++i) {
    const int channel = slot_of_[i];
    raw_[i] = channel < 0 ? config_.gap_value : raw_from_kpa(config_.channels[static_cast<std::size_t>(channel)], 0.0);
  }
}

void ModbusOutput::fill_registers(SteadyClock::time_point now) noexcept {
  const Command& command = commands_.read();
  const bool vented = command.sequence <= vented_through_.load(std::memory_order_acquire);
  const bool fresh = to_ns(now) - last_set_ns_.load(std::memory_order_acquire) <= watchdog_.count();
  if (command.sequence != 0 && !vented && !fresh && !watchdog_active_) {
    watchdog_active_ = true;
    watchdog_trips_.fetch_add(1, std::memory_order_relaxed);
  }
  if (fresh) watchdog_active_ = false;
  if (command.sequence == 0 || vented || !fresh) {
    fill_zeros();
    return;
  }
  for (std::size_t i = 0; i < raw_.size(); ++i) {
    const int index = slot_of_[i];
    if (index < 0) {
      raw_[i] = config_.gap_value;
      continue;
    }
    const ModbusChannel& channel = config_.channels[static_cast<std::size_t>(index)];
    raw_[i] = raw_from_kpa(
        channel, command.kpa[static_cast<std::size_t>(channel.fma)][static_cast<std::size_t>(channel.chamber)]);
  }
}

int ModbusOutput::write_registers() noexcept { return modbus_write_registers(ctx_, first_, span_, raw_.data()); }

int ModbusOutput::read_back() noexcept {
  // Without read-back the values just written stand for what the outputs do.
  if (config_.readback == ReadbackRegisters::kNone) {
    publish_readback(raw_);
    return 0;
  }
  const int rc = config_.readback == ReadbackRegisters::kHolding
                     ? modbus_read_registers(ctx_, config_.readback_base, span_, read_.data())
                     : modbus_read_input_registers(ctx_, config_.readback_base, span_, read_.data());
  if (rc == -1) return -1;
  publish_readback(read_);
  return rc;
}

void ModbusOutput::publish_readback(const std::vector<std::uint16_t>& raw) noexcept {
  Readback& slot = readbacks_.back();
  slot.kpa = {};
  for (std::size_t i = 0; i < raw.size(); ++i) {
    const int index = slot_of_[i];
    if (index < 0) continue;
    const ModbusChannel& channel = config_.channels[static_cast<std::size_t>(index)];
    slot.kpa[static_cast<std::size_t>(channel.fma)][static_cast<std::size_t>(channel.chamber)] =
        kpa_from_raw(channel, raw[i]);
  }
  slot.valid = true;
  readbacks_.publish();
}

void ModbusOutput::handle_error(int error, const std::string& what) {
  retry_ = true;
  set_health(DeviceHealth::kRecovering);
  const std::string text = "modbus " + endpoint() + ": " + what + ": " + modbus_strerror(error);
  // An exception reply is the device refusing this request; the link itself is fine.
  if (error >= EMBXILFUN && error <= EMBXGTAR) {
    counters_.device_errors.fetch_add(1, std::memory_order_relaxed);
    set_error(text);
    return;
  }
  // A timeout may leave a late reply in the stream (libmodbus would then reject the next reply
  // for its transaction id), so it ends the connection like a reset does.
  if (error == ETIMEDOUT) counters_.timeouts.fetch_add(1, std::memory_order_relaxed);
  set_error(text + "; reconnecting");
  disconnect();
}

bool ModbusOutput::write_cycle() {
  if (retry_) counters_.retries.fetch_add(1, std::memory_order_relaxed);
  if (write_registers() == -1) {
    const int error = errno;
    handle_error(error, "write registers " + range_text(first_, span_));
    return connected_;
  }
  counters_.frames.fetch_add(1, std::memory_order_relaxed);
  last_write_ns_.store(to_ns(SteadyClock::now()), std::memory_order_release);
  link_worked_ = true;
  if (read_back() == -1) {
    const int error = errno;
    handle_error(error, "read back registers " + range_text(config_.readback_base, span_));
    return connected_;
  }
  if (configure_pending_) {
    // After the pressures: a module that kept its configuration through the link loss (the
    // usual case) gets them back first.
    std::string step;
    if (configure_module_watchdog(step) == -1) {
      const int error = errno;
      handle_error(error, step);
      disconnect();  // refused or not: the next connection configures it again
      return false;
    }
    configure_pending_ = false;
  }
  retry_ = false;
  set_health(DeviceHealth::kOk);
  return true;
}

void ModbusOutput::run() {
  Backoff backoff(config_.backoff_min, config_.backoff_max);
  auto next = SteadyClock::now();
  while (!stop_.requested()) {
    if (!connected_) {
      // A link that worked is made again at once (a late reply costs one response timeout, not
      // a backoff on top); one that fails again waits, longer each time.
      if (link_worked_) {
        link_worked_ = false;
        backoff.reset();
      } else if (!stop_.sleep_for(backoff.next())) {
        break;
      }
      if (!connect()) continue;
      counters_.reconnects.fetch_add(1, std::memory_order_relaxed);
      configure_pending_ = config_.module_watchdog.has_value();  // it may have power-cycled
      next = SteadyClock::now();
    }
    fill_registers(SteadyClock::now());
    if (!write_cycle()) continue;
    next += config_.write_period;
    const auto now = SteadyClock::now();
    if (next < now) next = now;  // overran: no burst of writes to catch up
    if (!stop_.sleep_until(next)) break;
  }
  // Best effort: the regulators must not keep the last pressure after we leave.
  if (!connected_) connect();
  if (connected_) {
    fill_zeros();
    if (write_registers() != -1) counters_.frames.fetch_add(1, std::memory_order_relaxed);
  }
  disconnect();
}

}  // namespace softarm::hardware
