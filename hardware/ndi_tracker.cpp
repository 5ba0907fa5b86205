#include "hardware/ndi_tracker.hpp"

#include <boost/asio/error.hpp>

#include <algorithm>
#include <cstdio>
#include <utility>

namespace softarm::hardware {
namespace {

using std::chrono::milliseconds;

constexpr int kMaxPinitRounds = 4;  // PHSR:02 + PINIT rounds before giving up

std::string hex2(int value) { return ndi::hex(static_cast<std::uint32_t>(value) & 0xFFu, 2); }

// A received line for an error message: printable bytes as they are, others as \xNN.
std::string quoted(std::string_view line) {
  constexpr std::size_t kMaxShown = 96;
  std::string out = "'";
  for (std::size_t i = 0; i < line.size() && i < kMaxShown; ++i) {
    const auto c = static_cast<unsigned char>(line[i]);
    if (c >= 0x20 && c < 0x7F) {
      out.push_back(static_cast<char>(c));
    } else if (c == '\n') {
      out += "\\n";
    } else {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\x%02X", c);
      out += buf;
    }
  }
  if (line.size() > kMaxShown) out += "...";
  return out + "'";
}

std::string handle_list(const std::vector<int>& handles) {
  std::string out;
  for (const int h : handles) out += (out.empty() ? "" : " ") + hex2(h);
  return out.empty() ? "none" : out;
}

}  // namespace

NdiTracker::NdiTracker(NdiConfig config) : config_(std::move(config)) {
  if (config_.device.empty()) throw DeviceError("NDI: no serial device configured");
  if (ndi::comm_params(config_.baud) == nullptr) {
    throw DeviceError("NDI: baud " + std::to_string(config_.baud) + " not supported (115200 or 921600)");
  }
  if (config_.port_handles.size() > static_cast<std::size_t>(kMaxTools)) {
    throw DeviceError("NDI: more than " + std::to_string(kMaxTools) + " port handles configured");
  }
  for (const int h : config_.port_handles) {
    if (h < 1 || h > 0xFF) throw DeviceError("NDI: port handle " + std::to_string(h) + " out of range 01..FF");
  }
  if (config_.tools < 0 || config_.tools > kMaxTools) {
    throw DeviceError("NDI: tools must be 0.." + std::to_string(kMaxTools));
  }
  if (!(config_.poll_rate_hz > 0.0) || config_.poll_rate_hz > 1000.0) {
    throw DeviceError("NDI: poll rate must be in (0, 1000] Hz");
  }
  if (config_.reply_timeout.count() <= 0 || config_.slow_reply_timeout.count() <= 0 ||
      config_.baud_switch_delay.count() < 0) {
    throw DeviceError("NDI: timeouts must be positive");
  }
  if (config_.max_consecutive_failures < 1) throw DeviceError("NDI: max_consecutive_failures must be >= 1");
  if (config_.recover_after.count() <= 0 || !Backoff::valid(config_.backoff_min, config_.backoff_max)) {
    throw DeviceError("NDI: recover_after and backoffs must be > 0 and backoff_max >= backoff_min");
  }
}

NdiTracker::~NdiTracker() { stop(); }

std::vector<int> NdiTracker::tool_handles() const {
  std::lock_guard lock(handles_mutex_);
  return handles_;
}

bool NdiTracker::latest(TrackerFrame& out) noexcept {
  const TrackerFrame& frame = frames_.read();
  if (frame.sequence == 0) return false;
  out = frame;
  return true;
}

// ---------------------------------------------------------------------------------------------
// Exchanges

NdiTracker::Exchange NdiTracker::read_reply(SteadyClock::time_point deadline, bool count_timeout) {
  Exchange ex;
  for (;;) {
    const auto left = std::chrono::ceil<milliseconds>(deadline - SteadyClock::now());
    const auto ec =
        left.count() > 0 ? port_.read_line(line_, left) : boost::system::error_code(boost::asio::error::timed_out);
    if (ec == boost::asio::error::timed_out) {
      if (count_timeout) counters_.timeouts.fetch_add(1, std::memory_order_relaxed);
      ex.outcome = Outcome::kTimeout;
      return ex;
    }
    if (ec == boost::asio::error::message_size) {  // a flood without '\r'
      counters_.skipped.fetch_add(1, std::memory_order_relaxed);
      continue;
    }
    if (ec) {
      ex.outcome = Outcome::kIoError;
      ex.detail = ec.message();
      return ex;
    }
    ex.received = SteadyClock::now();
    ndi::Reply reply;
    if (ndi::check_reply(line_, reply) == ndi::ParseError::kNone) {
      ex.payload.assign(reply.payload);
      ex.skipped_bytes = reply.skipped_bytes;
      if (reply.is_error) {
        counters_.device_errors.fetch_add(1, std::memory_order_relaxed);
        ex.outcome = Outcome::kDeviceError;
        ex.error = reply.error;
      } else {
        ex.outcome = Outcome::kOk;
      }
      return ex;
    }
    // A line no reply could be (bytes outside printable ASCII, or nothing before '\r') is line
    // noise: skip it and resynchronise on the next '\r'. A printable line is a corrupted reply.
    if (line_.empty() || ndi::has_unprintable(line_)) {
      counters_.skipped.fetch_add(1, std::memory_order_relaxed);
      continue;
    }
    counters_.crc_errors.fetch_add(1, std::memory_order_relaxed);
    ex.outcome = Outcome::kCrcError;
    ex.payload = line_;
    return ex;
  }
}

NdiTracker::Exchange NdiTracker::attempt(std::string_view wire, milliseconds timeout, bool count_timeout) {
  // Whatever is still queued belongs to an earlier failed exchange (a late reply after a timeout).
  port_.flush_input();
  const auto deadline = SteadyClock::now() + timeout;
  if (!wire.empty()) {
    if (const auto ec = port_.write_all(wire, timeout)) {
      Exchange ex;
      ex.outcome = Outcome::kIoError;
      ex.detail = "write: " + ec.message();
      return ex;
    }
  }
  return read_reply(deadline, count_timeout);
}

template <typename Parse>
NdiTracker::Exchange NdiTracker::request(std::string_view command, milliseconds timeout, Parse&& parse) {
  const std::string wire = ndi::frame_command(command);
  Exchange ex;
  for (int tries = 0; tries < 2; ++tries) {
    if (tries > 0) counters_.retries.fetch_add(1, std::memory_order_relaxed);
    ex = attempt(wire, timeout);
    if (ex.outcome == Outcome::kOk) {
      ex.parse_error = parse(std::string_view(ex.payload));
      if (ex.parse_error == ndi::ParseError::kNone) {
        if (ex.skipped_bytes > 0) counters_.skipped.fetch_add(1, std::memory_order_relaxed);
        return ex;
      }
      if (ex.skipped_bytes > 0) {
        // The CRC matched only a suffix of a corrupted line, by chance: the line was bad.
        counters_.crc_errors.fetch_add(1, std::memory_order_relaxed);
        ex.outcome = Outcome::kCrcError;
      } else {
        counters_.skipped.fetch_add(1, std::memory_order_relaxed);
        ex.outcome = Outcome::kMalformed;
      }
    }
    // ERRORxx: the device understood and refused; a hung-up line will not come back by retrying.
    if (ex.outcome == Outcome::kDeviceError || ex.outcome == Outcome::kIoError) return ex;
  }
  return ex;
}

std::string NdiTracker::describe(const Exchange& ex, milliseconds timeout) {
  switch (ex.outcome) {
    case Outcome::kOk: return "replied " + quoted(ex.payload);
    case Outcome::kDeviceError:
      return "replied ERROR" + hex2(static_cast<int>(ex.error)) + " (" + ndi::describe(ex.error) + ")";
    case Outcome::kCrcError: return "reply with a bad CRC " + quoted(ex.payload);
    case Outcome::kMalformed:
      return "unexpected reply " + quoted(ex.payload) + " (" + ndi::to_string(ex.parse_error) + ")";
    case Outcome::kTimeout: return "no reply within " + std::to_string(timeout.count()) + " ms";
    case Outcome::kIoError: return "I/O error: " + ex.detail;
  }
  return "unknown outcome";
}

void NdiTracker::fail_step(std::string_view command, const Exchange& ex, milliseconds timeout) {
  throw DeviceError("NDI: " + std::string(command) + ": " + describe(ex, timeout));
}

// ---------------------------------------------------------------------------------------------
// Start-up

void NdiTracker::expect_okay(std::string_view command, milliseconds timeout) {
  const Exchange ex = request(command, timeout, [](std::string_view p) {
    return p == "OKAY" ? ndi::ParseError::kNone : ndi::ParseError::kBadRecord;
  });
  if (ex.outcome != Outcome::kOk) fail_step(command, ex, timeout);
}

NdiTracker::Exchange NdiTracker::init() {
  return request("INIT:", config_.slow_reply_timeout,
                 [](std::string_view p) { return p == "OKAY" ? ndi::ParseError::kNone : ndi::ParseError::kBadRecord; });
}

NdiTracker::Exchange NdiTracker::break_and_wait() {
  // A break resets the device from any rate; it says RESET at 9600 when it is ready again.
  Exchange ex;
  if (const auto ec = port_.set_baud(ndi::kResetBaud)) {
    ex.outcome = Outcome::kIoError;
    ex.detail = "setting the line to 9600: " + ec.message();
    return ex;
  }
  port_.flush_input();
  const auto deadline = SteadyClock::now() + config_.slow_reply_timeout;
  if (const auto ec = port_.send_break()) {
    ex.outcome = Outcome::kIoError;
    ex.detail = "serial break: " + ec.message();
    return ex;
  }
  return read_reply(deadline);
}

void NdiTracker::reset_device(const std::string& init_answer) {
  Exchange ex;
  const char* how = nullptr;
  if (config_.soft_reset) {
    // Sent at the rate the device listens at now; it answers at 9600 once it has reset. The line
    // switches after the same pause as after COMM: a UART must have sent the command first.
    how = "soft RESET";
    port_.flush_input();
    const auto deadline = SteadyClock::now() + config_.slow_reply_timeout;
    if (const auto ec = port_.write_all(ndi::frame_plain_command("RESET", ""), config_.reply_timeout)) {
      ex.outcome = Outcome::kIoError;
      ex.detail = "write: " + ec.message();
    } else if (config_.baud_switch_delay.count() > 0 && !stop_.sleep_for(config_.baud_switch_delay)) {
      ex.outcome = Outcome::kIoError;
      ex.detail = "stopped";
    } else if (const auto baud_ec = port_.set_baud(ndi::kResetBaud)) {
      ex.outcome = Outcome::kIoError;
      ex.detail = "setting the line to 9600: " + baud_ec.message();
    } else {
      ex = read_reply(deadline);
    }
  } else {
    how = "serial break";
    ex = break_and_wait();
  }
  if (ex.outcome == Outcome::kOk && ex.payload == "RESET") return;
  const std::string got = ex.outcome == Outcome::kOk ? "replied " + quoted(ex.payload) + ", not RESET"
                                                     : describe(ex, config_.slow_reply_timeout);
  throw DeviceError("NDI: INIT: " + init_answer + "; reset by " + how + ": " + got);
}

void NdiTracker::initialise_here() {
  // INIT: answers at once in setup mode; a device still tracking (a session that ended without
  // TSTOP:) refuses it: reset it and try once more.
  if (const Exchange first = init(); first.outcome != Outcome::kOk) {
    reset_device(describe(first, config_.slow_reply_timeout));
    if (const Exchange second = init(); second.outcome != Outcome::kOk) {
      fail_step("INIT: (after the reset)", second, config_.slow_reply_timeout);
    }
  }
}

void NdiTracker::find_device() {
  // Where the previous session left it: at the streaming rate (a crash, or a stop that sent only
  // TSTOP:) or at 9600 (power-up, a reset, a clean stop with COMM:00000). Whatever answers VER at
  // a rate, even with an error, listens there; bytes at another rate are noise to its UART.
  const std::string probe = ndi::frame_command(kProbeCommand);
  const unsigned rates[] = {config_.baud, ndi::kResetBaud};
  std::string tried;
  for (const unsigned rate : rates) {
    if (rate == ndi::kResetBaud && !config_.soft_reset) {
      const Exchange reset = break_and_wait();
      if (reset.outcome == Outcome::kOk && reset.payload == "RESET") {
        initialise_here();
        return;
      }
      tried += "; serial break: " + (reset.outcome == Outcome::kOk ? "replied " + quoted(reset.payload)
                                                                   : describe(reset, config_.slow_reply_timeout));
    }
    if (const auto ec = port_.set_baud(rate)) {
      throw DeviceError("NDI: setting the line to " + std::to_string(rate) + ": " + ec.message());
    }
    // Silence here is an answer (not at this rate), not a device timing out.
    const Exchange answer = attempt(probe, config_.reply_timeout, false);
    if (answer.outcome == Outcome::kOk || answer.outcome == Outcome::kDeviceError) {
      initialise_here();
      return;
    }
    if (answer.outcome == Outcome::kIoError) fail_step(kProbeCommand, answer, config_.reply_timeout);
    tried += (tried.empty() ? "" : "; ") + std::string("at ") + std::to_string(rate) +
             " baud: " + describe(answer, config_.reply_timeout);
  }
  throw DeviceError("NDI: " + std::string(kProbeCommand) + ": no answer at any rate (" + tried + ")");
}

ndi::PortHandleList NdiTracker::phsr(int which) {
  ndi::PortHandleList list;
  const std::string command = "PHSR:0" + std::to_string(which);
  const Exchange ex =
      request(command, config_.reply_timeout, [&list](std::string_view p) { return ndi::parse_phsr(p, list); });
  if (ex.outcome != Outcome::kOk) fail_step(command, ex, config_.reply_timeout);
  return list;
}

void NdiTracker::bring_up() {
  port_.close();  // a line that hung up (a USB adapter unplugged) comes back only reopened
  if (const auto ec = port_.open(config_.device, config_.baud)) {
    throw DeviceError("NDI: open " + config_.device + ": " + ec.message());
  }
  find_device();

  // COMM: the OKAY comes at the old rate, then the device switches.
  const std::string comm = std::string("COMM:") + ndi::comm_params(config_.baud);
  expect_okay(comm, config_.reply_timeout);
  if (config_.baud_switch_delay.count() > 0) std::this_thread::sleep_for(config_.baud_switch_delay);
  if (const auto ec = port_.set_baud(config_.baud)) {
    throw DeviceError("NDI: switching the line to " + std::to_string(config_.baud) + ": " + ec.message());
  }

  // Handles a previous session left behind.
  const ndi::PortHandleList stale = phsr(1);
  for (int i = 0; i < stale.count; ++i) expect_okay("PHF:" + hex2(stale.entries[i].handle), config_.reply_timeout);

  // Initialising a tool can reveal another (a splitter), hence the rounds.
  for (int round = 0;; ++round) {
    const ndi::PortHandleList pending = phsr(2);
    if (pending.count == 0) break;
    if (round == kMaxPinitRounds) {
      std::vector<int> left;
      for (int i = 0; i < pending.count; ++i) left.push_back(pending.entries[i].handle);
      throw DeviceError("NDI: PHSR:02 still lists " + handle_list(left) + " after " + std::to_string(kMaxPinitRounds) +
                        " rounds of PINIT");
    }
    for (int i = 0; i < pending.count; ++i) {
      expect_okay("PINIT:" + hex2(pending.entries[i].handle), config_.slow_reply_timeout);
    }
  }

  // D: dynamic tracking priority (tools that move).
  const ndi::PortHandleList to_enable = phsr(3);
  for (int i = 0; i < to_enable.count; ++i) {
    expect_okay("PENA:" + hex2(to_enable.entries[i].handle) + "D", config_.reply_timeout);
  }
  // PHSR:04 lists every enabled handle (ndicapi.h, NDI_ENABLED_HANDLES; not in HARDWARE.md),
  // so handles a previous session enabled, which PHSR:03 no longer lists, are found too.
  std::vector<int> enabled;
  const ndi::PortHandleList now_enabled = phsr(4);
  for (int i = 0; i < now_enabled.count; ++i) enabled.push_back(now_enabled.entries[i].handle);

  // A re-initialisation keeps the tools where start() found them: tool order is FMA order.
  std::vector<int> bound = tool_handles();
  if (bound.empty()) bound = config_.port_handles;
  if (!bound.empty()) {
    for (const int h : bound) {
      if (std::find(enabled.begin(), enabled.end(), h) == enabled.end()) {
        throw DeviceError("NDI: port handle " + hex2(h) + " is not among the enabled handles (" + handle_list(enabled) +
                          ")");
      }
    }
  } else {
    const std::size_t want = config_.tools > 0 ? static_cast<std::size_t>(config_.tools)
                                               : std::min(enabled.size(), static_cast<std::size_t>(kMaxTools));
    if (want == 0) throw DeviceError("NDI: PHSR:04 lists no enabled port handles: no tools to track");
    if (enabled.size() < want) {
      throw DeviceError("NDI: " + std::to_string(want) + " tools configured, " + std::to_string(enabled.size()) +
                        " enabled (" + handle_list(enabled) + ")");
    }
    bound.assign(enabled.begin(), enabled.begin() + static_cast<std::ptrdiff_t>(want));
  }
  {
    std::lock_guard lock(handles_mutex_);
    handles_ = std::move(bound);
  }

  expect_okay("TSTART:", config_.slow_reply_timeout);
  last_system_status_ = 0;
}

void NdiTracker::start() {
  if (thread_.joinable()) throw DeviceError("NDI: start() while running; stop() first");
  set_health(DeviceHealth::kStopped);
  {
    std::lock_guard lock(handles_mutex_);
    handles_.clear();
  }
  port_.clear_interrupt();
  stop_.reset();
  try {
    bring_up();
  } catch (const DeviceError& e) {
    set_error(e.what());
    port_.close();
    throw;
  }
  set_error("");
  set_health(DeviceHealth::kOk);
  thread_ = std::thread([this] { run(); });
}

// ---------------------------------------------------------------------------------------------
// Streaming

void NdiTracker::stop() noexcept {
  stop_.request();
  port_.interrupt();  // a re-initialisation in progress gives up its waits at once
  if (thread_.joinable()) thread_.join();
  port_.clear_interrupt();
  try {
    if (port_.is_open()) {
      // Best effort, one attempt each: setup mode, and 9600, where the next session (and a
      // power-up) looks first.
      (void)attempt(ndi::frame_command("TSTOP:"), config_.reply_timeout);
      if (port_.baud() != ndi::kResetBaud) {
        (void)attempt(ndi::frame_command(std::string("COMM:") + ndi::kResetCommParams), config_.reply_timeout);
      }
      port_.close();
    }
  } catch (...) {
    port_.close();
  }
  set_health(DeviceHealth::kStopped);
}

bool NdiTracker::recover() {
  Backoff backoff(config_.backoff_min, config_.backoff_max);
  for (;;) {
    const auto wait = backoff.next();
    try {
      bring_up();
      counters_.reconnects.fetch_add(1, std::memory_order_relaxed);
      return true;
    } catch (const DeviceError& e) {
      if (stop_.requested()) return false;
      set_error(std::string(e.what()) + " (re-initialising the device; next try in " + std::to_string(wait.count()) +
                " ms)");
    }
    if (!stop_.sleep_for(wait)) return false;
  }
}

void NdiTracker::run() noexcept {
  const auto period =
      std::chrono::duration_cast<SteadyClock::duration>(std::chrono::duration<double>(1.0 / config_.poll_rate_hz));
  auto next = SteadyClock::now();
  auto last_good = next;
  int failures = 0;
  try {
    for (;;) {
      if (!stop_.sleep_until(next)) return;
      // Absolute deadlines keep the rate; after an overrun (a stall) start afresh, no burst.
      next += period;
      if (const auto now = SteadyClock::now(); next < now) next = now;
      if (poll_once()) {
        failures = 0;
        last_good = SteadyClock::now();
        set_health(DeviceHealth::kOk);
        continue;
      }
      if (stop_.requested()) return;
      set_health(DeviceHealth::kRecovering);
      ++failures;
      if (failures < config_.max_consecutive_failures && SteadyClock::now() - last_good < config_.recover_after) {
        continue;  // a passing fault: the retries and the next polls may see it go
      }
      // A reset device, one that power-cycled (back at 9600), one that left tracking, a line
      // that hung up: polling cannot bring any of them back.
      set_error(last_error() + " (" + std::to_string(failures) + " failed polls in a row: re-initialising the device)");
      if (!recover()) return;
      failures = 0;
      last_good = next = SteadyClock::now();
    }
  } catch (...) {  // allocation failure while building a message
    set_health(DeviceHealth::kFailed);
  }
}

bool NdiTracker::poll_once() {
  const Exchange ex =
      request("TX:0001", config_.reply_timeout, [this](std::string_view p) { return ndi::parse_tx(p, tx_); });
  if (ex.outcome != Outcome::kOk) {
    set_error("NDI: TX:0001: " + describe(ex, config_.reply_timeout));
    return false;
  }
  publish(tx_, ex.received);
  if (tx_.system_status != last_system_status_) {
    last_system_status_ = tx_.system_status;
    const std::uint16_t bad =
        tx_.system_status & (ndi::kSystemSyncError | ndi::kSystemCrcError | ndi::kSystemHardwareFailure);
    if (bad != 0) {
      std::string what;
      if (bad & ndi::kSystemSyncError) what += " sync error";
      if (bad & ndi::kSystemCrcError) what += " CRC error";
      if (bad & ndi::kSystemHardwareFailure) what += " hardware failure";
      set_error("NDI: TX:0001: system status " + ndi::hex(tx_.system_status, 4) + ":" + what);
    }
  }
  return true;
}

void NdiTracker::publish(const ndi::TxReply& reply, SteadyClock::time_point received) noexcept {
  TrackerFrame& frame = frames_.back();
  frame.sequence = ++sequence_;
  frame.received = received;
  frame.device_frame = 0;
  frame.tools = static_cast<int>(handles_.size());
  bool have_frame_number = false;
  for (int i = 0; i < kMaxTools; ++i) {
    ToolPose& tool = frame.tool[i];
    tool = ToolPose{};
    if (i >= frame.tools) {
      tool.status = ToolStatus::kDisabled;
      continue;
    }
    const ndi::TxRecord* record = nullptr;
    for (int k = 0; k < reply.count; ++k) {
      if (reply.records[k].handle == handles_[i]) record = &reply.records[k];
    }
    if (record == nullptr) continue;  // not in the reply: as good as MISSING
    if (record->has_status && !have_frame_number) {
      frame.device_frame = record->frame;
      have_frame_number = true;
    }
    switch (record->state) {
      case ndi::HandleState::kMissing: tool.status = ToolStatus::kMissing; break;
      case ndi::HandleState::kDisabled:
      case ndi::HandleState::kUnoccupied: tool.status = ToolStatus::kDisabled; break;
      case ndi::HandleState::kValid: {
        // Partly in volume (0x80) still gives a usable pose; only 0x40 marks it outside.
        tool.status = (record->port_status & ndi::kPortOutOfVolume) ? ToolStatus::kOutOfVolume : ToolStatus::kOk;
        tool.position_mm = Eigen::Vector3d(record->position_mm[0], record->position_mm[1], record->position_mm[2]);
        tool.rotation = Eigen::Quaterniond(record->q[0], record->q[1], record->q[2], record->q[3]).normalized();
        tool.rms_mm = record->rms_mm;
        break;
      }
    }
  }
  frames_.publish();
  counters_.frames.fetch_add(1, std::memory_order_relaxed);
}

}  // namespace softarm::hardware
