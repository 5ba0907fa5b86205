// ModbusOutput against the in-process Modbus TCP server on 127.0.0.1: every channel in one
// function-16 request, the HARDWARE.md scaling at p_min / p_max / midpoints and clamped beyond,
// read-back (holding and lagged input registers), the watchdog, vent() and stop() zeroing,
// exception replies, dropped connections, stalls and slow replies, start-up errors, and
// real-time calls that never allocate.
#include "hardware/modbus_output.hpp"

#include <gtest/gtest.h>
#include <modbus.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <memory>
#include <mutex>
#include <new>
#include <span>
#include <string>
#include <thread>
#include <vector>

#include "hardware/modbus_emulator.hpp"

#include "tests/allocation_counter.hpp"
#include "tests/hardware/driver_support.hpp"

namespace softarm::hardware {
namespace {

using testing::t_allocations;

using namespace std::chrono_literals;
using Registers = std::vector<std::uint16_t>;

using testing::closed_port;
using testing::start_error;
using testing::wait_until;

ChamberPressures uniform(double kpa) {
  ChamberPressures p{};
  for (auto& fma : p) fma.fill(kpa);
  return p;
}

// Channel k = 3 fma + chamber sits at register 5 - k: the mapping, not the order, decides.
std::vector<ModbusChannel> six_channels() {
  std::vector<ModbusChannel> channels;
  for (int fma = 0; fma < 2; ++fma) {
    for (int chamber = 0; chamber < 3; ++chamber) {
      ModbusChannel c;
      c.fma = fma;
      c.chamber = chamber;
      c.address = 5 - (3 * fma + chamber);
      c.raw_min = 0;
      c.raw_max = 4095;
      c.p_min_kpa = 0.0;
      c.p_max_kpa = 100.0;
      channels.push_back(c);
    }
  }
  return channels;
}

class ModbusOutputTest : public ::testing::Test {
 protected:
  void SetUp() override { start_emulator(ModbusEmulatorConfig{}); }

  void start_emulator(ModbusEmulatorConfig config, ModbusEmulator::WriteCallback on_write = {}) {
    if (emulator_) emulator_->stop();
    emulator_ = std::make_unique<ModbusEmulator>(config, std::move(on_write));
    emulator_->start();
  }

  ModbusConfig output_config() const {
    ModbusConfig config;
    config.host = "127.0.0.1";
    config.port = emulator_->port();
    config.unit_id = 7;
    config.channels = six_channels();
    config.write_period = 10ms;
    config.response_timeout = 1000ms;  // generous: a loaded machine must not fake a timeout
    config.fault_after = 3000ms;       // tests of a sustained loss shorten it
    config.watchdog = 5000ms;          // tests of the watchdog shorten it
    config.backoff_min = 50ms;
    config.backoff_max = 200ms;
    return config;
  }

  // The first `n` output registers equal `want`.
  bool outputs_are(const Registers& want) const {
    const Registers got = emulator_->outputs();
    return std::equal(want.begin(), want.end(), got.begin());
  }
  bool outputs_zero() const { return outputs_are(Registers(6, 0)); }

  std::unique_ptr<ModbusEmulator> emulator_;
};

TEST_F(ModbusOutputTest, OneRequestCarriesEveryChannel) {
  std::mutex mutex;
  int callback_first = -1;
  Registers callback_values;
  start_emulator(ModbusEmulatorConfig{}, [&](int first, std::span<const std::uint16_t> values) {
    std::lock_guard lock(mutex);
    callback_first = first;
    callback_values.assign(values.begin(), values.end());
  });
  ModbusOutput output(output_config());
  EXPECT_EQ(output.span(), 6);
  EXPECT_EQ(output.first_address(), 0);
  output.start();
  EXPECT_EQ(output.health(), DeviceHealth::kOk);
  EXPECT_TRUE(outputs_zero());  // start() wrote zeros before returning
  EXPECT_GE(emulator_->write_requests(), 1u);

  ChamberPressures p{};
  for (int fma = 0; fma < 2; ++fma) {
    for (int chamber = 0; chamber < 3; ++chamber) p[fma][chamber] = 10.0 * (3 * fma + chamber + 1);
  }
  output.set(p);
  // Register 5 - k holds round(p_k / 100 * 4095), p_k = 10 (k + 1) kPa.
  const Registers want = {2457, 2048, 1638, 1229, 819, 410};
  ASSERT_TRUE(wait_until([&] { return outputs_are(want); })) << ::testing::PrintToString(emulator_->outputs());

  // Paced by write_period, not a tight loop: 20 more writes take at least ~19 periods.
  const std::uint64_t requests = emulator_->write_requests();
  const auto began = SteadyClock::now();
  ASSERT_TRUE(wait_until([&] { return emulator_->write_requests() >= requests + 20; }));
  EXPECT_GE(SteadyClock::now() - began, 150ms);
  {
    std::lock_guard lock(mutex);
    EXPECT_EQ(callback_first, 0);
    EXPECT_EQ(callback_values, want);
  }
  output.stop();
  EXPECT_EQ(emulator_->values_written(), 6 * emulator_->write_requests());
  EXPECT_EQ(emulator_->last_write_first(), 0);
  EXPECT_EQ(emulator_->last_write_count(), 6);
  EXPECT_EQ(emulator_->last_unit_id(), 7);
  EXPECT_EQ(output.counters().frames.load(), emulator_->write_requests());
  EXPECT_EQ(emulator_->read_requests(), 0u);  // no read-back configured
  EXPECT_EQ(output.counters().device_errors.load(), 0u);
  EXPECT_EQ(output.counters().timeouts.load(), 0u);
  // The callback writes this test's locals: stop its thread before they go (ThreadSanitizer saw
  // the last write's callback race with their destruction).
  emulator_->stop();
}

TEST_F(ModbusOutputTest, ScalingFollowsTheFormulaAndClamps) {
  ModbusConfig config = output_config();
  ModbusChannel a;  // ADAM-6224-like 12-bit, 0..100 kPa, register 0
  a.fma = 0;
  a.chamber = 0;
  a.address = 0;
  ModbusChannel b = a;  // live zero: 6554..32767 over 20..600 kPa, register 1
  b.chamber = 1;
  b.address = 1;
  b.raw_min = 6554;
  b.raw_max = 32767;
  b.p_min_kpa = 20.0;
  b.p_max_kpa = 600.0;
  ModbusChannel c = a;  // inverted signal, register 2
  c.chamber = 2;
  c.address = 2;
  c.raw_min = 4095;
  c.raw_max = 0;
  ModbusChannel d = a;  // WAGO-like 0..0x7FFF over 0..200 kPa, register 4 (3 is a gap)
  d.fma = 1;
  d.address = 4;
  d.raw_max = 0x7FFF;
  d.p_max_kpa = 200.0;
  config.channels = {a, b, c, d};
  config.gap_value = 0x1234;
  ModbusOutput output(config);
  EXPECT_EQ(output.span(), 5);
  output.start();

  const auto apply = [&](double pa, double pb, double pc, double pd, const Registers& want) {
    ChamberPressures p{};
    p[0] = {pa, pb, pc};
    p[1][0] = pd;
    output.set(p);
    EXPECT_TRUE(wait_until([&] { return outputs_are(want); }))
        << pa << " " << pb << " " << pc << " " << pd << ": " << ::testing::PrintToString(emulator_->outputs());
  };
  apply(0.0, 20.0, 0.0, 0.0, {0, 6554, 4095, 0x1234, 0});               // p_min
  apply(100.0, 600.0, 100.0, 200.0, {4095, 32767, 0, 0x1234, 32767});   // p_max
  apply(50.0, 310.0, 50.0, 100.0, {2048, 19661, 2048, 0x1234, 16384});  // x.5 rounds away from 0
  apply(25.0, 165.0, 75.0, 50.0, {1024, 13107, 1024, 0x1234, 8192});    // quarter points
  apply(-30.0, 1000.0, 150.0, -5.0, {0, 32767, 0, 0x1234, 0});          // clamped
  apply(50.0, 0.0, 50.0, 100.0, {2048, 6554, 2048, 0x1234, 16384});     // 0 kPa below p_min
  const double nan = std::numeric_limits<double>::quiet_NaN();
  apply(nan, nan, nan, 100.0, {0, 6554, 4095, 0x1234, 16384});  // non-finite: 0 kPa
  EXPECT_EQ(emulator_->last_write_count(), 5);
  EXPECT_EQ(emulator_->values_written(), 5 * emulator_->write_requests());
  EXPECT_NEAR(kpa_from_raw(b, 19661), 310.0, 580.0 / 26213.0);  // within one raw step
}

TEST_F(ModbusOutputTest, ReadBackReportsTheDevicesHoldingRegisters) {
  ModbusEmulatorConfig emulator_config;
  emulator_config.readback = ReadbackRegisters::kHolding;
  emulator_config.readback_base = 0x200;
  start_emulator(emulator_config);
  ModbusConfig config = output_config();
  config.readback = ReadbackRegisters::kHolding;
  config.readback_base = 0x200;
  ModbusOutput output(config);
  ChamberPressures back{};
  EXPECT_FALSE(output.readback(back));
  output.start();
  ASSERT_TRUE(output.readback(back));  // start() read the zeros back
  EXPECT_EQ(back[1][2], 0.0);

  ChamberPressures p{};
  p[0] = {12.0, 34.0, 56.0};
  p[1] = {78.0, 90.0, 5.0};
  output.set(p);
  const double quantum = 100.0 / 4095.0;
  ASSERT_TRUE(wait_until([&] {
    if (!output.readback(back)) return false;
    for (int f = 0; f < 2; ++f) {
      for (int c = 0; c < 3; ++c) {
        if (std::abs(back[f][c] - p[f][c]) > 0.5 * quantum + 1e-9) return false;
      }
    }
    return true;
  }));
  EXPECT_GT(emulator_->read_requests(), 0u);
}

TEST_F(ModbusOutputTest, ReadBackFollowsALaggingDevice) {
  ModbusEmulatorConfig emulator_config;
  emulator_config.readback = ReadbackRegisters::kInput;
  emulator_config.readback_base = 0x10;
  emulator_config.readback_time_constant_s = 0.2;
  start_emulator(emulator_config);
  ModbusConfig config = output_config();
  config.readback = ReadbackRegisters::kInput;
  config.readback_base = 0x10;
  ModbusOutput output(config);
  output.start();
  output.set(uniform(80.0));
  const auto stepped = SteadyClock::now();
  ASSERT_TRUE(wait_until([&] { return emulator_->output(0) == 3276; }));
  ChamberPressures back{};
  ASSERT_TRUE(output.readback(back));
  EXPECT_LT(back[0][0], 60.0);  // not the value written: the device's own, still rising
  // It rises monotonically to the set point, as a first-order lag does (63 % after 0.2 s).
  double previous = back[0][0];
  bool monotonic = true;
  ASSERT_TRUE(wait_until(
      [&] {
        output.readback(back);
        monotonic = monotonic && back[0][0] >= previous - 1e-9;
        previous = back[0][0];
        return back[0][0] > 79.0;
      },
      3000ms));
  EXPECT_TRUE(monotonic);
  EXPECT_GE(SteadyClock::now() - stepped, 500ms);  // 0.2 s * ln(80) ~ 0.88 s
}

TEST_F(ModbusOutputTest, WithoutReadBackTheWrittenValuesAreReported) {
  ModbusOutput output(output_config());
  output.start();
  output.set(uniform(150.0));  // above p_max: written, and reported, as 100 kPa
  ChamberPressures back{};
  ASSERT_TRUE(wait_until([&] { return output.readback(back) && back[1][1] == 100.0; }));
  EXPECT_EQ(back[0][0], 100.0);
}

TEST_F(ModbusOutputTest, WatchdogZeroesOutputsWhenSetStops) {
  ModbusConfig config = output_config();
  config.watchdog = 100ms;
  ModbusOutput output(config);
  output.start();
  // Called every millisecond, like a control loop, until the value is out; then never again.
  SteadyClock::time_point set_at;
  ASSERT_TRUE(wait_until([&] {
    set_at = SteadyClock::now();
    output.set(uniform(60.0));
    return outputs_are(Registers(6, 2457));
  }));
  ASSERT_TRUE(wait_until([&] { return outputs_zero(); }, 2000ms));
  const auto zeroed_after = SteadyClock::now() - set_at;
  EXPECT_GE(zeroed_after, 100ms);
  EXPECT_LE(zeroed_after, 1200ms);  // a watchdog period and a few writes, on a busy machine
  EXPECT_EQ(output.watchdog_trips(), 1u);
  EXPECT_EQ(output.health(), DeviceHealth::kOk);  // a safety action, not a device fault

  // set() applies again.
  ASSERT_TRUE(wait_until([&] {
    output.set(uniform(30.0));
    return outputs_are(Registers(6, 1229));
  }));
  EXPECT_EQ(output.watchdog_trips(), 1u);
}

TEST_F(ModbusOutputTest, VentZeroesUntilTheNextSet) {
  ModbusOutput output(output_config());
  output.start();
  output.set(uniform(60.0));
  ASSERT_TRUE(wait_until([&] { return outputs_are(Registers(6, 2457)); }));
  const auto vented_at = SteadyClock::now();
  std::thread([&] { output.vent(); }).join();  // from another thread, as an e-stop would
  ASSERT_TRUE(wait_until([&] { return outputs_zero(); }, 1000ms));
  EXPECT_LT(SteadyClock::now() - vented_at, 600ms);  // a few write periods, on a busy machine (watchdog: 5 s)
  ChamberPressures back{};
  ASSERT_TRUE(wait_until([&] { return output.readback(back) && back[0][0] == 0.0; }));
  EXPECT_EQ(output.watchdog_trips(), 0u);

  output.set(uniform(30.0));
  ASSERT_TRUE(wait_until([&] { return outputs_are(Registers(6, 1229)); }, 500ms));
}

TEST_F(ModbusOutputTest, StopWritesZerosBeforeDisconnecting) {
  ModbusOutput output(output_config());
  output.start();
  output.set(uniform(60.0));
  ASSERT_TRUE(wait_until([&] { return outputs_are(Registers(6, 2457)); }));
  output.stop();
  EXPECT_TRUE(outputs_zero()) << ::testing::PrintToString(emulator_->outputs());
  EXPECT_EQ(output.health(), DeviceHealth::kStopped);
  EXPECT_TRUE(wait_until([&] { return !emulator_->connected(); }, 500ms));

  // Restartable, and the command from before stop() does not come back.
  output.start();
  const std::uint64_t requests = emulator_->write_requests();
  ASSERT_TRUE(wait_until([&] { return emulator_->write_requests() >= requests + 5; }));
  EXPECT_TRUE(outputs_zero()) << ::testing::PrintToString(emulator_->outputs());
  output.set(uniform(30.0));
  ASSERT_TRUE(wait_until([&] { return outputs_are(Registers(6, 1229)); }));
  output.stop();
  EXPECT_TRUE(outputs_zero());
}

TEST_F(ModbusOutputTest, ExceptionRepliesAreCountedAndShowInHealth) {
  ModbusOutput output(output_config());
  output.start();
  output.set(uniform(20.0));
  ASSERT_TRUE(wait_until([&] { return outputs_are(Registers(6, 819)); }));

  emulator_->set_exception(MODBUS_EXCEPTION_SLAVE_OR_SERVER_FAILURE);
  ASSERT_TRUE(wait_until([&] { return output.counters().device_errors.load() >= 3; }));
  EXPECT_EQ(output.health(), DeviceHealth::kRecovering);
  EXPECT_NE(output.last_error().find(modbus_strerror(EMBXSFAIL)), std::string::npos) << output.last_error();
  EXPECT_NE(output.last_error().find("127.0.0.1:" + std::to_string(emulator_->port())), std::string::npos);
  EXPECT_GE(output.counters().retries.load(), 2u);
  output.set(uniform(40.0));  // refused while the device fails
  const std::uint64_t refused = emulator_->exceptions_sent();
  ASSERT_TRUE(wait_until([&] { return emulator_->exceptions_sent() >= refused + 3; }));
  EXPECT_TRUE(outputs_are(Registers(6, 819)));

  emulator_->clear_exception();
  ASSERT_TRUE(wait_until([&] { return output.health() == DeviceHealth::kOk && outputs_are(Registers(6, 1638)); }));
  EXPECT_EQ(output.counters().reconnects.load(), 0u);  // the link was never the problem
  EXPECT_EQ(emulator_->connections(), 1u);

  // A single one: counted once, health back at the next write.
  const std::uint64_t errors = output.counters().device_errors.load();
  emulator_->set_exception(MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS, 1);
  ASSERT_TRUE(wait_until([&] { return output.counters().device_errors.load() == errors + 1; }));
  ASSERT_TRUE(wait_until([&] { return output.health() == DeviceHealth::kOk; }));
  EXPECT_EQ(output.counters().device_errors.load(), errors + 1);
}

TEST_F(ModbusOutputTest, DroppedConnectionReconnectsAndWritesResume) {
  ModbusOutput output(output_config());
  output.start();
  output.set(uniform(20.0));
  ASSERT_TRUE(wait_until([&] { return outputs_are(Registers(6, 819)); }));
  emulator_->drop_connection();
  // A link that worked is made again at once (no backoff): kRecovering may last no longer than
  // the reconnect, so what shows is the count.
  ASSERT_TRUE(
      wait_until([&] { return output.counters().reconnects.load() >= 1 && output.health() == DeviceHealth::kOk; }));
  EXPECT_FALSE(output.failed(SteadyClock::now()));
  output.set(uniform(40.0));
  ASSERT_TRUE(wait_until([&] { return outputs_are(Registers(6, 1638)); }));
  EXPECT_EQ(output.counters().reconnects.load(), 1u);
  EXPECT_EQ(emulator_->connections(), 2u);
  EXPECT_NE(output.last_error().find("reconnecting"), std::string::npos) << output.last_error();
}

TEST_F(ModbusOutputTest, StallCountsTimeoutsAndRecovers) {
  ModbusConfig config = output_config();
  config.response_timeout = 100ms;
  ModbusOutput output(config);
  output.start();
  output.set(uniform(20.0));
  ASSERT_TRUE(wait_until([&] { return outputs_are(Registers(6, 819)); }));
  emulator_->stall_for(600ms);
  const auto stalled_at = SteadyClock::now();
  ASSERT_TRUE(wait_until([&] { return output.counters().timeouts.load() >= 1; }, 600ms));
  EXPECT_EQ(output.health(), DeviceHealth::kRecovering);
  // The message moves on as the driver reconnects: look for the timeout among what it says.
  EXPECT_TRUE(
      wait_until([&] { return output.last_error().find(modbus_strerror(ETIMEDOUT)) != std::string::npos; }, 600ms))
      << output.last_error();
  output.set(uniform(40.0));
  ASSERT_TRUE(
      wait_until([&] { return output.health() == DeviceHealth::kOk && outputs_are(Registers(6, 1638)); }, 3000ms));
  EXPECT_GE(SteadyClock::now() - stalled_at, 600ms);
  EXPECT_GE(emulator_->ignored_requests(), 1u);
  EXPECT_GE(output.counters().reconnects.load(), 1u);
}

TEST_F(ModbusOutputTest, SlowRepliesAreFineUntilTheyExceedTheResponseTimeout) {
  ModbusConfig config = output_config();
  config.response_timeout = 400ms;
  ModbusOutput output(config);
  output.start();
  output.set(uniform(20.0));
  emulator_->set_reply_delay(20ms);
  std::uint64_t requests = emulator_->write_requests();
  const auto began = SteadyClock::now();
  ASSERT_TRUE(wait_until([&] { return emulator_->write_requests() >= requests + 10; }));
  EXPECT_GE(SteadyClock::now() - began, 180ms);  // one write per reply: ~20 ms each
  EXPECT_EQ(output.counters().timeouts.load(), 0u);
  EXPECT_EQ(output.health(), DeviceHealth::kOk);

  emulator_->set_reply_delay(800ms);
  ASSERT_TRUE(wait_until([&] { return output.counters().timeouts.load() >= 1; }));
  EXPECT_EQ(output.health(), DeviceHealth::kRecovering);
  emulator_->set_reply_delay(0ms);
  requests = emulator_->write_requests();
  ASSERT_TRUE(
      wait_until([&] { return output.health() == DeviceHealth::kOk && emulator_->write_requests() > requests + 5; }));
}

// Issue 9, item 13: one error used to end a trial (health kRecovering was an actuator fault, and
// 9 timeouts in 16 s under load ended one after 2.5 s). Now a late reply or two cost a reconnect;
// only fault_after without a successful write is a failure.
TEST_F(ModbusOutputTest, LateRepliesAreNoFailureASustainedLossIs) {
  ModbusConfig config = output_config();
  config.response_timeout = 100ms;
  config.fault_after = 400ms;
  ModbusOutput output(config);
  output.start();
  constexpr int kTimeouts = 10;
  bool failed = false;
  const auto keep_setting = [&](std::chrono::milliseconds d) {
    const auto until = SteadyClock::now() + d;
    while (SteadyClock::now() < until) {
      output.set(uniform(20.0));
      failed = failed || output.failed(SteadyClock::now());
      std::this_thread::sleep_for(1ms);
    }
  };
  keep_setting(100ms);
  ASSERT_TRUE(outputs_are(Registers(6, 819)));
  for (int i = 0; i < kTimeouts; ++i) {
    const std::uint64_t timeouts = output.counters().timeouts.load();
    emulator_->stall_for(120ms);  // the request in flight gets no answer: one late reply
    keep_setting(120ms);
    ASSERT_TRUE(wait_until([&] {
      output.set(uniform(20.0));
      failed = failed || output.failed(SteadyClock::now());
      return output.counters().timeouts.load() > timeouts && output.health() == DeviceHealth::kOk;
    })) << i;
    keep_setting(150ms);
  }
  EXPECT_FALSE(failed) << "a single late reply failed the outputs";
  EXPECT_GE(output.counters().timeouts.load(), static_cast<std::uint64_t>(kTimeouts));
  EXPECT_GE(output.counters().reconnects.load(), static_cast<std::uint64_t>(kTimeouts));

  // A module that stops answering: failed once no write has gone through for fault_after.
  emulator_->stall_for(2000ms);
  const auto stalled = SteadyClock::now();
  ASSERT_TRUE(wait_until(
      [&] {
        output.set(uniform(20.0));
        return output.failed(SteadyClock::now());
      },
      2000ms));
  const auto after = SteadyClock::now() - stalled;
  EXPECT_GE(after, 400ms - config.write_period);
  EXPECT_LT(after, 1000ms) << "fault_after plus a write period, on a busy machine";
  // And back once writes go through again.
  ASSERT_TRUE(wait_until(
      [&] {
        output.set(uniform(20.0));
        return !output.failed(SteadyClock::now());
      },
      5000ms));
  EXPECT_EQ(output.health(), DeviceHealth::kOk);
}

// Issue 9, item 12: the module's own watchdog, armed at every connect, vents when the writes
// stop: here the module stops hearing them (a stall), as it would after a crash of the server.
TEST_F(ModbusOutputTest, ModuleWatchdogIsArmedAtConnectAndVentsWhenWritesStop) {
  ModbusEmulatorConfig emulator_config;
  emulator_config.watchdog_register = 0x1000;
  emulator_config.watchdog_unit_ms = 100;
  emulator_config.safe_values_register = 0x1100;
  start_emulator(emulator_config);
  ModbusConfig config = output_config();
  config.response_timeout = 100ms;
  config.fault_after = 400ms;
  config.channels[5].raw_min = 4095;  // channel 5 (register 0) inverted: it vents at 4095, not 0
  config.channels[5].raw_max = 0;
  config.module_watchdog = ModbusModuleWatchdog{
      .timeout_register = 0x1000, .timeout = 250ms, .timeout_unit_ms = 100, .safe_values_register = 0x1100};
  ModbusOutput output(config);
  output.start();
  EXPECT_EQ(emulator_->watchdog_timeout(), 300ms) << "250 ms in 100 ms counts, rounded up";
  EXPECT_EQ(emulator_->holding_register(0x1000), 3);
  const Registers vent = {4095, 0, 0, 0, 0, 0};  // by register
  Registers safe;
  for (int i = 0; i < 6; ++i) safe.push_back(emulator_->holding_register(0x1100 + i));
  EXPECT_EQ(safe, vent) << "each channel's 0 kPa";
  EXPECT_TRUE(outputs_are(vent));
  const Registers pressurised = {4095 - 819, 819, 819, 819, 819, 819};

  ASSERT_TRUE(wait_until([&] {
    output.set(uniform(20.0));
    return outputs_are(pressurised);
  }));
  emulator_->stall_for(1500ms);
  const auto stalled = SteadyClock::now();
  ASSERT_TRUE(wait_until(
      [&] {
        output.set(uniform(20.0));
        return outputs_are(vent);
      },
      1500ms))
      << ::testing::PrintToString(emulator_->outputs());
  const auto vented_after = SteadyClock::now() - stalled;
  std::printf("[ module watchdog ] vented %.0f ms after the writes stopped (timeout 300 ms)\n",
              std::chrono::duration<double, std::milli>(vented_after).count());
  EXPECT_GE(vented_after, 250ms);
  EXPECT_LT(vented_after, 800ms);
  EXPECT_EQ(emulator_->watchdog_trips(), 1u);
  // Once it answers again, the driver reconnects, arms it again and the pressures come back.
  ASSERT_TRUE(wait_until(
      [&] {
        output.set(uniform(20.0));
        return outputs_are(pressurised);
      },
      5000ms));
  EXPECT_GE(emulator_->connections(), 2u);
  output.stop();
}

TEST_F(ModbusOutputTest, AModuleWithoutTheWatchdogRegisterFailsStart) {
  ModbusConfig config = output_config();
  config.module_watchdog = ModbusModuleWatchdog{.timeout_register = 0x1000};
  ModbusOutput output(config);
  const std::string message = start_error(output);
  EXPECT_NE(message.find("writing the module watchdog's timeout to register 4096"), std::string::npos) << message;
  EXPECT_NE(message.find(modbus_strerror(EMBXILADD)), std::string::npos) << message;
}

TEST(ModbusEmulator, RegistersBetweenItsBlocksAreRefused) {
  ModbusEmulator emulator(ModbusEmulatorConfig{.registers = 6, .watchdog_register = 0x1000});
  emulator.start();
  modbus_t* client = modbus_new_tcp("127.0.0.1", emulator.port());
  ASSERT_NE(client, nullptr);
  ASSERT_EQ(modbus_connect(client), 0);
  std::uint16_t value = 7;
  EXPECT_EQ(modbus_write_registers(client, 5, 1, &value), 1);
  EXPECT_EQ(modbus_write_registers(client, 0x1000, 1, &value), 1);
  EXPECT_EQ(modbus_write_registers(client, 0x800, 1, &value), -1);  // inside the mapping's span: a gap
  EXPECT_EQ(errno, EMBXILADD);
  EXPECT_EQ(modbus_read_registers(client, 5, 2, &value), -1);  // runs off the outputs
  EXPECT_EQ(emulator.watchdog_timeout(), 7ms);
  modbus_close(client);
  modbus_free(client);
}

TEST_F(ModbusOutputTest, StartAgainstAClosedPortThrowsNamingHostAndPort) {
  ModbusConfig config = output_config();
  config.port = closed_port();
  ModbusOutput output(config);
  const std::string message = start_error(output);
  EXPECT_NE(message.find("127.0.0.1:" + std::to_string(config.port)), std::string::npos) << message;
  EXPECT_NE(message.find(modbus_strerror(ECONNREFUSED)), std::string::npos) << message;
  EXPECT_EQ(output.health(), DeviceHealth::kStopped);
  output.stop();
}

TEST_F(ModbusOutputTest, StartThrowsWhenTheDeviceRefusesTheRegisters) {
  ModbusConfig config = output_config();
  for (ModbusChannel& c : config.channels) c.address += 100;  // the emulator maps 0..7 only
  ModbusOutput output(config);
  const std::string message = start_error(output);
  EXPECT_NE(message.find("127.0.0.1:" + std::to_string(config.port)), std::string::npos) << message;
  EXPECT_NE(message.find(modbus_strerror(EMBXILADD)), std::string::npos) << message;
  EXPECT_NE(message.find("100..105"), std::string::npos) << message;
  EXPECT_EQ(output.health(), DeviceHealth::kStopped);
  EXPECT_GE(emulator_->exceptions_sent(), 1u);
}

// Found by the modbus_request fuzz target: the emulator's mapping is one block from the outputs
// to the read-back registers, and it took writes anywhere in it (the gap, the read-back itself)
// and reported them as output writes. A module has only its outputs to write.
TEST_F(ModbusOutputTest, StartThrowsWhenTheRegistersAreNotTheModulesOutputs) {
  ModbusEmulatorConfig device;
  device.readback = ReadbackRegisters::kHolding;
  device.readback_base = 0x200;
  int writes = 0;
  start_emulator(device, [&writes](int, std::span<const std::uint16_t>) { ++writes; });
  for (const int first : {6, 0x100, 0x200}) {  // past the 8 outputs; the gap; the read-back
    SCOPED_TRACE(first);
    ModbusConfig config = output_config();
    for (ModbusChannel& c : config.channels) c.address += first;
    ModbusOutput output(config);
    const std::string message = start_error(output);
    EXPECT_NE(message.find(modbus_strerror(EMBXILADD)), std::string::npos) << message;
  }
  EXPECT_EQ(emulator_->write_requests(), 0u);
  EXPECT_EQ(writes, 0);
  // Reading the read-back registers is still fine.
  ModbusConfig config = output_config();
  config.readback = ReadbackRegisters::kHolding;
  config.readback_base = 0x200;
  ModbusOutput output(config);
  output.start();
  EXPECT_GE(emulator_->read_requests(), 1u);
  output.stop();
  emulator_->stop();  // before `writes`, which its callback counts, goes
}

TEST_F(ModbusOutputTest, RealTimeCallsNeverAllocate) {
  ModbusOutput output(output_config());
  output.start();
  ChamberPressures back{};
  const ChamberPressures p = uniform(42.0);
  const long before = t_allocations;
  for (int i = 0; i < 2000; ++i) {
    output.set(p);
    if (i % 500 == 0) output.vent();
    output.readback(back);
    (void)output.health();
    (void)output.watchdog_trips();
  }
  EXPECT_EQ(t_allocations, before);
}

TEST(ModbusOutputConfig, RejectsUnusableConfigurations) {
  const auto make = [](auto change) {
    ModbusConfig config;
    config.channels = six_channels();
    change(config);
    ModbusOutput output(config);
  };
  EXPECT_NO_THROW(make([](ModbusConfig&) {}));
  EXPECT_THROW(make([](ModbusConfig& c) { c.channels.clear(); }), DeviceError);
  EXPECT_THROW(make([](ModbusConfig& c) { c.channels[1].address = c.channels[0].address; }), DeviceError);
  EXPECT_THROW(make([](ModbusConfig& c) { c.channels[1].chamber = c.channels[0].chamber; }), DeviceError);
  EXPECT_THROW(make([](ModbusConfig& c) { c.channels[0].fma = control::kMaxFmas; }), DeviceError);
  EXPECT_THROW(make([](ModbusConfig& c) { c.channels[0].address = 200; }), DeviceError);  // span 201
  EXPECT_THROW(make([](ModbusConfig& c) { c.channels[0].raw_max = c.channels[0].raw_min; }), DeviceError);
  EXPECT_THROW(make([](ModbusConfig& c) { c.channels[0].raw_max = 70000; }), DeviceError);
  EXPECT_THROW(make([](ModbusConfig& c) { c.channels[0].p_max_kpa = 0.0; }), DeviceError);
  EXPECT_THROW(make([](ModbusConfig& c) { c.unit_id = 300; }), DeviceError);
  EXPECT_THROW(make([](ModbusConfig& c) { c.watchdog = 0ms; }), DeviceError);
  EXPECT_THROW(make([](ModbusConfig& c) { c.fault_after = c.response_timeout; }), DeviceError);
  const auto with_watchdog = [&](auto change) {
    make([&](ModbusConfig& c) {
      c.module_watchdog = ModbusModuleWatchdog{.timeout_register = 0x1000, .safe_values_register = 0x1100};
      change(*c.module_watchdog);
    });
  };
  EXPECT_NO_THROW(with_watchdog([](ModbusModuleWatchdog&) {}));
  EXPECT_THROW(with_watchdog([](ModbusModuleWatchdog& w) { w.timeout_register = 3; }), DeviceError);  // an output
  EXPECT_THROW(with_watchdog([](ModbusModuleWatchdog& w) { w.safe_values_register = 4; }), DeviceError);
  EXPECT_THROW(with_watchdog([](ModbusModuleWatchdog& w) { w.safe_values_register = 0x0FFD; }), DeviceError);
  EXPECT_THROW(with_watchdog([](ModbusModuleWatchdog& w) { w.safe_values_register = 65533; }), DeviceError);
  EXPECT_THROW(with_watchdog([](ModbusModuleWatchdog& w) { w.timeout = 15ms; }), DeviceError);  // 2 write periods
  EXPECT_THROW(with_watchdog([](ModbusModuleWatchdog& w) { w.timeout_unit_ms = 0; }), DeviceError);
  EXPECT_THROW(with_watchdog([](ModbusModuleWatchdog& w) { w.timeout = 70000ms; }), DeviceError);  // 70000 counts
  EXPECT_THROW(make([](ModbusConfig& c) {
                 c.readback = ReadbackRegisters::kHolding;
                 c.readback_base = 65533;
               }),
               DeviceError);
}

}  // namespace
}  // namespace softarm::hardware
