// The NDI driver against the emulator over a real pseudo-terminal: the start-up sequence (incl.
// the baud switch and the reset paths), 40 Hz frames carrying the emulator's poses, MISSING and
// out-of-volume tools, and every fault the emulator injects: bad CRCs, stalls, garbage, ERRORxx,
// slow replies and a hang-up. Every wait has a deadline and waits for a condition.
#include "hardware/ndi_tracker.hpp"

#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <functional>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "hardware/ndi_emulator.hpp"
#include "hardware/ndi_protocol.hpp"
#include "hardware/serial_port.hpp"
#include "tests/hardware/driver_support.hpp"

namespace softarm::hardware {
namespace {

using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;
using testing::start_error;
using testing::wait_until;

NdiConfig config_for(const NdiEmulator& emulator) {
  NdiConfig config;
  config.device = emulator.device_path();
  config.reply_timeout = 200ms;
  config.slow_reply_timeout = 400ms;
  config.baud_switch_delay = 20ms;  // the emulator reads a command within it on a loaded machine
  config.soft_reset = true;         // a pseudo-terminal carries no break
  return config;
}

std::uint64_t frames(const NdiTracker& t) { return t.counters().frames.load(); }

// Waits for `n` more frames than now.
bool more_frames(const NdiTracker& t, std::uint64_t n, std::chrono::milliseconds timeout = 2s) {
  const std::uint64_t target = frames(t) + n;
  return wait_until([&] { return frames(t) >= target; }, timeout);
}

// The newest frame once one newer than `after` arrived that satisfies `pred`.
template <typename Pred>
bool frame_where(NdiTracker& t, Pred pred, TrackerFrame& out, std::chrono::milliseconds timeout = 2s) {
  return wait_until([&] { return t.latest(out) && pred(out); }, timeout);
}

std::vector<std::string> texts(const std::vector<NdiEmulatorCommand>& log) {
  std::vector<std::string> out;
  for (const auto& c : log) out.push_back(c.text);
  return out;
}

// ---------------------------------------------------------------------------------------------
// The emulator and the serial port on their own

TEST(NdiEmulator, AnswersBothCommandFormsAndChecksCrcs) {
  NdiEmulator emulator;
  SerialPort port;
  ASSERT_FALSE(port.open(emulator.device_path(), 9600));
  std::string line;
  const auto ask = [&](std::string_view wire) {
    EXPECT_FALSE(port.write_all(wire, 200ms));
    EXPECT_FALSE(port.read_line(line, 500ms)) << wire;
    ndi::Reply reply;
    EXPECT_EQ(ndi::check_reply(line, reply), ndi::ParseError::kNone) << line;
    return std::string(reply.payload);
  };
  EXPECT_EQ(ask("PHSR:0"
                "0"
                "\r"),
            "ERROR04");                                      // CRC form without a CRC
  EXPECT_EQ(ask("INIT:0000\r"), "ERROR04");                  // wrong CRC
  EXPECT_EQ(ask(ndi::frame_command("PHSR:00")), "ERROR10");  // before INIT
  EXPECT_EQ(ask("INIT \r"), "OKAY");                         // plain form
  EXPECT_EQ(ask(ndi::frame_command("TX:0001")), "ERROR0C");  // TX before TSTART
  EXPECT_EQ(ask(ndi::frame_command("NOPE:")), "ERROR01");
  EXPECT_EQ(ask("PHSR 02\r"), "020A0010B001");
  EXPECT_EQ(ask(ndi::frame_command("PENA:0AD")), "ERROR0E");  // not initialised yet
  EXPECT_EQ(ask(ndi::frame_command("PINIT:0F")), "ERROR08");
  EXPECT_EQ(emulator.stats().bad_command_crcs, 2u);
  const auto log = emulator.commands();
  ASSERT_GE(log.size(), 4u);
  EXPECT_EQ(log[3].text, "INIT ");
  EXPECT_EQ(log[3].baud, 9600u);
}

// The emulator keeps to its line speed as a UART does (item 11: it used to answer at any rate,
// which hid a driver that looked for the device at 9600 only).
TEST(NdiEmulator, UnderstandsOnlyItsOwnLineSpeed) {
  NdiEmulator emulator;  // at 9600 after power-up
  SerialPort port;
  ASSERT_FALSE(port.open(emulator.device_path(), 115200));
  std::string line;
  const auto ask = [&](std::string_view wire, std::chrono::milliseconds timeout = 300ms) {
    port.flush_input();
    EXPECT_FALSE(port.write_all(wire, 200ms));
    if (port.read_line(line, timeout)) return std::string("(no reply)");
    ndi::Reply reply;
    EXPECT_EQ(ndi::check_reply(line, reply), ndi::ParseError::kNone) << line;
    return std::string(reply.payload);
  };
  EXPECT_EQ(ask(ndi::frame_command("INIT:")), "(no reply)");
  EXPECT_GT(emulator.stats().framing_errors, 0u);
  EXPECT_TRUE(emulator.commands().empty()) << "bytes at the wrong rate are no command";

  ASSERT_FALSE(port.set_baud(9600));
  EXPECT_EQ(ask(ndi::frame_command("INIT:")), "OKAY");
  EXPECT_EQ(ask(ndi::frame_command("COMM:50000")), "OKAY");  // at the old rate
  EXPECT_EQ(emulator.baud(), 115200u);
  EXPECT_EQ(ask(ndi::frame_command("PHSR:00")), "(no reply)");  // still at 9600 on this side
  ASSERT_FALSE(port.set_baud(115200));
  EXPECT_EQ(ask(ndi::frame_command("PHSR:00")), "020A0010B001");

  // RESET answers at 9600: a side still at 115200 gets junk without a '\r'.
  EXPECT_EQ(ask("RESET \r", 500ms), "(no reply)");
  EXPECT_EQ(emulator.stats().garbled_replies, 1u);
  EXPECT_EQ(emulator.baud(), 9600u);
  ASSERT_FALSE(port.set_baud(9600));
  EXPECT_EQ(ask(ndi::frame_command("COMM:00000")), "OKAY");  // 9600 already: no change
  EXPECT_EQ(emulator.baud(), 9600u);
}

TEST(NdiEmulator, SerialReadTimesOutOnSilence) {
  NdiEmulator emulator;
  SerialPort port;
  ASSERT_FALSE(port.open(emulator.device_path(), 115200));
  EXPECT_EQ(port.baud(), 115200u);
  std::string line;
  const auto t0 = Clock::now();
  EXPECT_EQ(port.read_line(line, 50ms), boost::asio::error::timed_out);
  const auto waited = Clock::now() - t0;
  EXPECT_GE(waited, 45ms);
  EXPECT_LT(waited, 500ms);
  EXPECT_FALSE(port.send_break());  // a no-op on a pty, but not an error
}

// ---------------------------------------------------------------------------------------------
// Start-up

TEST(NdiTracker, StartupSequenceSwitchesBaudAndStartsTracking) {
  NdiEmulatorConfig ec;
  ec.stale_handles = 1;  // handle 0C, left by a "previous session"
  NdiEmulator emulator(ec);
  NdiTracker tracker(config_for(emulator));
  EXPECT_EQ(tracker.health(), DeviceHealth::kStopped);
  tracker.start();
  EXPECT_EQ(tracker.health(), DeviceHealth::kOk);
  EXPECT_TRUE(emulator.tracking());
  EXPECT_EQ(emulator.baud(), 115200u);
  EXPECT_EQ(tracker.tool_handles(), (std::vector<int>{0x0A, 0x0B}));
  ASSERT_TRUE(emulator.wait_for_command("TX:0001", 1s));
  tracker.stop();
  EXPECT_EQ(tracker.health(), DeviceHealth::kStopped);
  EXPECT_FALSE(emulator.tracking());

  const auto log = emulator.commands();
  // The VER:4 at 115200 (where a crashed session would have left the device) reached a device
  // at 9600 as framing errors: not understood, not answered, not logged.
  EXPECT_GT(emulator.stats().framing_errors, 0u);
  const std::vector<std::string> expected = {"VER:4",    "INIT:",    "COMM:50000", "PHSR:01", "PHF:0C",
                                             "PHSR:02",  "PINIT:0A", "PINIT:0B",   "PHSR:02", "PHSR:03",
                                             "PENA:0AD", "PENA:0BD", "PHSR:04",    "TSTART:", "TX:0001"};
  ASSERT_GE(log.size(), expected.size() + 2);
  const auto all = texts(log);
  EXPECT_EQ(std::vector<std::string>(all.begin(), all.begin() + static_cast<long>(expected.size())), expected);
  // VER, INIT and COMM at the power-up rate, everything after COMM's OKAY at the new one.
  for (std::size_t i = 0; i < 3; ++i) EXPECT_EQ(log[i].baud, 9600u) << log[i].text;
  for (std::size_t i = 3; i < log.size(); ++i) EXPECT_EQ(log[i].baud, 115200u) << log[i].text;
  // The end: setup mode, and back at 9600 for whoever comes next.
  EXPECT_EQ(all[all.size() - 2], "TSTOP:");
  EXPECT_EQ(all.back(), "COMM:00000");
  // The emulator switches after its OKAY has gone out: it may be a moment behind stop().
  EXPECT_TRUE(wait_until([&] { return emulator.baud() == 9600u; }, 2s)) << emulator.baud();
  for (std::size_t i = expected.size(); i + 2 < all.size(); ++i) EXPECT_EQ(all[i], "TX:0001");
  EXPECT_EQ(tracker.counters().timeouts.load(), 0u) << "silence at the wrong rate is no device timeout";
}

TEST(NdiTracker, FastRateSendsComm6) {
  NdiEmulator emulator;
  NdiConfig config = config_for(emulator);
  config.baud = 921600;
  NdiTracker tracker(config);
  tracker.start();
  ASSERT_TRUE(emulator.wait_for_command("TX:0001", 1s));
  EXPECT_EQ(emulator.baud(), 921600u);
  tracker.stop();
  const auto log = emulator.commands();
  ASSERT_GE(log.size(), 4u);
  EXPECT_EQ(log[2].text, "COMM:60000");
  EXPECT_EQ(log[3].baud, 921600u);
  // The emulator switches after its OKAY has gone out: it may be a moment behind stop().
  EXPECT_TRUE(wait_until([&] { return emulator.baud() == 9600u; }, 2s)) << emulator.baud();  // COMM:00000 at the end
}

TEST(NdiTracker, ConfigurationIsChecked) {
  NdiConfig config;
  EXPECT_THROW(NdiTracker{config}, DeviceError);  // no device
  config.device = "/nonexistent/tty";
  config.baud = 57600;
  EXPECT_THROW(NdiTracker{config}, DeviceError);
  config.baud = 115200;
  config.port_handles = {0x0A, 0x0B, 0x0C, 0x0D, 0x0E};
  EXPECT_THROW(NdiTracker{config}, DeviceError);
  config.port_handles = {0x100};
  EXPECT_THROW(NdiTracker{config}, DeviceError);
  config.port_handles.clear();
  config.poll_rate_hz = 0.0;
  EXPECT_THROW(NdiTracker{config}, DeviceError);
  config.poll_rate_hz = 40.0;
  NdiTracker tracker(config);
  const std::string message = start_error(tracker);  // a device that does not exist
  EXPECT_NE(message.find("NDI: open /nonexistent/tty"), std::string::npos) << message;
  EXPECT_EQ(tracker.health(), DeviceHealth::kStopped);
}

TEST(NdiTracker, NamedHandlesChooseTheToolOrder) {
  NdiEmulator emulator;  // default poses: tool i at (50 i, 20, -200) mm
  NdiConfig config = config_for(emulator);
  config.port_handles = {0x0B, 0x0A};
  NdiTracker tracker(config);
  tracker.start();
  TrackerFrame f;
  ASSERT_TRUE(frame_where(
      tracker, [](const TrackerFrame&) { return true; }, f));
  EXPECT_EQ(f.tools, 2);
  EXPECT_NEAR(f.tool[0].position_mm.x(), 50.0, 1e-9);  // emulator tool 1 on handle 0B
  EXPECT_NEAR(f.tool[1].position_mm.x(), 0.0, 1e-9);
  tracker.stop();
}

TEST(NdiTracker, NamedHandleThatIsNotThereFailsStart) {
  NdiEmulator emulator;
  NdiConfig config = config_for(emulator);
  config.port_handles = {0x0C};
  NdiTracker tracker(config);
  const std::string message = start_error(tracker);
  EXPECT_EQ(message, "NDI: port handle 0C is not among the enabled handles (0A 0B)");
  EXPECT_EQ(tracker.last_error(), message);
  EXPECT_EQ(tracker.health(), DeviceHealth::kStopped);
}

TEST(NdiTracker, ErrorAtStartupNamesTheStepAndTheCode) {
  NdiEmulator emulator;
  emulator.reply_error(0x08, "PENA");
  NdiTracker tracker(config_for(emulator));
  EXPECT_EQ(start_error(tracker), "NDI: PENA:0AD: replied ERROR08 (invalid port handle)");
  EXPECT_EQ(tracker.health(), DeviceHealth::kStopped);
  EXPECT_EQ(tracker.counters().device_errors.load(), 1u);
  EXPECT_EQ(tracker.counters().retries.load(), 0u);  // the device understood: no retry

  // The fault was one-off: a second start() picks up where the device is.
  tracker.start();
  EXPECT_TRUE(more_frames(tracker, 2));
  tracker.stop();
}

TEST(NdiTracker, SoftResetRecoversADeviceLeftTracking) {
  NdiEmulatorConfig ec;
  ec.start_tracking = true;  // a previous session never sent TSTOP:
  NdiEmulator emulator(ec);
  NdiTracker tracker(config_for(emulator));
  tracker.start();
  EXPECT_TRUE(more_frames(tracker, 2));
  tracker.stop();
  const auto all = texts(emulator.commands());
  ASSERT_GE(all.size(), 5u);
  EXPECT_EQ(all[0], "VER:4");   // at 9600: it listens there
  EXPECT_EQ(all[1], "INIT:");   // ERROR0C: still tracking
  EXPECT_EQ(all[2], "RESET ");  // the plain form
  EXPECT_EQ(all[3], "INIT:");
  EXPECT_EQ(all[4], "COMM:50000");
  EXPECT_EQ(tracker.counters().device_errors.load(), 1u);
}

// Issue 9, item 11: a session that crashed left the device tracking at the streaming rate. The
// driver finds it there (not at 9600, where it used to look only), resets it at that rate and
// hears its RESET at 9600.
TEST(NdiTracker, RestartAfterACrashFindsTheDeviceTrackingAtTheStreamingRate) {
  NdiEmulatorConfig ec;
  ec.start_tracking = true;
  ec.initial_baud = 115200;
  NdiEmulator emulator(ec);
  NdiTracker tracker(config_for(emulator));
  tracker.start();
  EXPECT_TRUE(more_frames(tracker, 2));
  tracker.stop();
  const auto log = emulator.commands();
  ASSERT_GE(log.size(), 5u);
  const std::vector<std::pair<std::string, unsigned>> expected = {
      {"VER:4", 115200}, {"INIT:", 115200}, {"RESET ", 115200}, {"INIT:", 9600}, {"COMM:50000", 9600}};
  for (std::size_t i = 0; i < expected.size(); ++i) {
    EXPECT_EQ(log[i].text, expected[i].first) << i;
    EXPECT_EQ(log[i].baud, expected[i].second) << log[i].text;
  }
  EXPECT_EQ(emulator.stats().garbled_replies, 0u) << "the driver listened at 9600 for the RESET";
}

// Item 11: a session that stopped with TSTOP: only (as softarm did) left it in setup mode at
// 115200: found there, no reset needed.
TEST(NdiTracker, RestartAfterAStopThatLeftTheDeviceAtTheStreamingRate) {
  NdiEmulatorConfig ec;
  ec.initial_baud = 115200;
  NdiEmulator emulator(ec);
  NdiTracker tracker(config_for(emulator));
  tracker.start();
  EXPECT_TRUE(more_frames(tracker, 2));
  tracker.stop();
  const auto log = emulator.commands();
  ASSERT_GE(log.size(), 3u);
  EXPECT_EQ(texts(std::vector<NdiEmulatorCommand>(log.begin(), log.begin() + 3)),
            (std::vector<std::string>{"VER:4", "INIT:", "COMM:50000"}));
  for (std::size_t i = 0; i < log.size(); ++i) EXPECT_EQ(log[i].baud, 115200u) << log[i].text;
}

// Item 11: one session after another on the same device, as a server restart does: each stop
// leaves it at 9600, and the next session (a new driver, as in a new process) starts at once.
TEST(NdiTracker, SessionAfterSessionOnTheSameDevice) {
  NdiEmulator emulator;
  for (int session = 0; session < 3; ++session) {
    SCOPED_TRACE(session);
    NdiTracker tracker(config_for(emulator));
    tracker.start();
    EXPECT_TRUE(more_frames(tracker, 2));
    EXPECT_EQ(emulator.baud(), 115200u);
    tracker.stop();
    // The emulator switches after its OKAY has gone out: it may be a moment behind stop().
    EXPECT_TRUE(wait_until([&] { return emulator.baud() == 9600u; }, 2s)) << emulator.baud();
    EXPECT_FALSE(emulator.tracking());
  }
  // Every session found the device at 9600 without resetting it.
  for (const std::string& text : texts(emulator.commands())) EXPECT_NE(text, "RESET ");
}

TEST(NdiTracker, BreakCannotResetAPseudoTerminal) {
  NdiEmulatorConfig ec;
  ec.start_tracking = true;
  NdiEmulator emulator(ec);
  NdiConfig config = config_for(emulator);
  config.soft_reset = false;
  NdiTracker tracker(config);
  EXPECT_EQ(start_error(tracker),  // a break cannot reset a pty
            "NDI: INIT: replied ERROR0C (invalid in current mode); reset by serial break: "
            "no reply within 400 ms");
}

TEST(NdiTracker, InitStillFailingAfterTheResetFailsStart) {
  NdiEmulator emulator;
  emulator.reply_error(0x10, "INIT", 2);
  NdiTracker tracker(config_for(emulator));
  EXPECT_EQ(start_error(tracker), "NDI: INIT: (after the reset): replied ERROR10 (system not initialised)");
  EXPECT_EQ(texts(emulator.commands()), (std::vector<std::string>{"VER:4", "INIT:", "RESET ", "INIT:"}));
}

TEST(NdiTracker, SilentDeviceFailsStartWithTheTimeout) {
  NdiEmulator emulator;
  emulator.stall(10s);
  NdiConfig config = config_for(emulator);
  config.slow_reply_timeout = 100ms;
  NdiTracker tracker(config);
  const auto t0 = Clock::now();
  EXPECT_EQ(start_error(tracker),
            "NDI: VER:4: no answer at any rate (at 115200 baud: no reply within 200 ms; "
            "at 9600 baud: no reply within 200 ms)");
  // One question at each rate: bounded by the timeouts.
  EXPECT_LT(Clock::now() - t0, 1s);
  EXPECT_EQ(tracker.counters().retries.load(), 0u);
}

// ---------------------------------------------------------------------------------------------
// Streaming

// The streaming tests' preamble: an emulator with its default poses (tool i at (50 i, 20, -200)
// mm), and start(), which starts a tracker on it (config_for(emulator), adjusted by `adjust`).
class NdiStreaming : public ::testing::Test {
 protected:
  NdiTracker& start(const std::function<void(NdiConfig&)>& adjust = {}) {
    NdiConfig config = config_for(emulator);
    if (adjust) adjust(config);
    tracker_ = std::make_unique<NdiTracker>(config);
    tracker_->start();
    return *tracker_;
  }

  NdiEmulator emulator;

 private:
  std::unique_ptr<NdiTracker> tracker_;  // declared after the emulator: destroyed before it
};

TEST(NdiTracker, FramesAt40HzCarryTheEmulatorsPoses) {
  const Eigen::Vector3d fixed_mm(12.34, -56.78, 250.5);
  const Eigen::Quaterniond fixed_rot(Eigen::AngleAxisd(0.3, Eigen::Vector3d(1, 2, 3).normalized()));
  NdiEmulator emulator({}, [&](int tool, double t_s) {
    ToolPose pose;
    pose.status = ToolStatus::kOk;
    if (tool == 0) {
      pose.position_mm = fixed_mm;
      pose.rotation = fixed_rot;
      pose.rms_mm = 0.07;
    } else {
      pose.position_mm = Eigen::Vector3d(100.0 * t_s, 0.0, -100.0);  // 100 mm/s along x
    }
    return pose;
  });
  NdiTracker tracker(config_for(emulator));
  tracker.start();
  TrackerFrame first;
  ASSERT_TRUE(frame_where(
      tracker, [](const TrackerFrame&) { return true; }, first));

  // Rate: frames published over one second of wall time.
  const std::uint64_t n0 = frames(tracker);
  const auto t0 = Clock::now();
  ASSERT_TRUE(wait_until([&] { return Clock::now() - t0 >= 1s; }, 2s));
  const double rate =
      static_cast<double>(frames(tracker) - n0) / std::chrono::duration<double>(Clock::now() - t0).count();
  // No bursts beyond the poll rate; below it only by what a loaded machine costs (after an
  // overrun the driver starts afresh rather than catching up: 32 Hz seen at a load of 8).
  EXPECT_GE(rate, 25.0);
  EXPECT_LE(rate, 55.0);

  TrackerFrame f;
  ASSERT_TRUE(tracker.latest(f));
  EXPECT_GT(f.sequence, first.sequence);
  EXPECT_EQ(f.sequence, frames(tracker));
  EXPECT_LT(Clock::now() - f.received, 200ms);
  // The device's own counter runs at its 40 Hz too.
  const double device_rate =
      (f.device_frame - first.device_frame) / std::chrono::duration<double>(f.received - first.received).count();
  EXPECT_GE(device_rate, 25.0);
  EXPECT_LE(device_rate, 55.0);

  EXPECT_EQ(f.tools, 2);
  EXPECT_EQ(f.tool[0].status, ToolStatus::kOk);
  EXPECT_NEAR((f.tool[0].position_mm - fixed_mm).norm(), 0.0, 0.01);  // 0.01 mm on the wire
  EXPECT_LT(f.tool[0].rotation.angularDistance(fixed_rot), 5e-4);     // 1e-4 per component
  EXPECT_NEAR(f.tool[0].rotation.norm(), 1.0, 1e-12);
  EXPECT_NEAR(f.tool[0].rms_mm, 0.07, 1e-4);
  EXPECT_EQ(f.tool[1].status, ToolStatus::kOk);
  EXPECT_GT(f.tool[1].position_mm.x(), first.tool[1].position_mm.x() + 50.0);  // moved ~100 mm
  EXPECT_NEAR(f.tool[1].position_mm.z(), -100.0, 1e-9);
  EXPECT_EQ(f.tool[2].status, ToolStatus::kDisabled);  // not configured
  EXPECT_EQ(f.tool[3].status, ToolStatus::kDisabled);

  EXPECT_EQ(tracker.counters().crc_errors.load(), 0u);
  EXPECT_EQ(tracker.counters().timeouts.load(), 0u);
  EXPECT_EQ(tracker.counters().retries.load(), 0u);
  EXPECT_EQ(tracker.counters().skipped.load(), 0u);
  tracker.stop();
}

TEST_F(NdiStreaming, MissingAndOutOfVolumeToolsKeepTheFrame) {
  NdiTracker& tracker = start();
  TrackerFrame f;
  emulator.set_missing(1, true);
  ASSERT_TRUE(frame_where(
      tracker, [](const TrackerFrame& x) { return x.tool[1].status == ToolStatus::kMissing; }, f));
  EXPECT_EQ(f.tool[0].status, ToolStatus::kOk);

  emulator.set_out_of_volume(0, true);
  ASSERT_TRUE(frame_where(
      tracker, [](const TrackerFrame& x) { return x.tool[0].status == ToolStatus::kOutOfVolume; }, f));
  EXPECT_NEAR(f.tool[0].position_mm.z(), -200.0, 1e-9);  // the pose is still reported
  EXPECT_EQ(f.tool[1].status, ToolStatus::kMissing);

  emulator.clear_faults();
  ASSERT_TRUE(frame_where(
      tracker,
      [](const TrackerFrame& x) { return x.tool[0].status == ToolStatus::kOk && x.tool[1].status == ToolStatus::kOk; },
      f));
  EXPECT_EQ(tracker.health(), DeviceHealth::kOk);
  EXPECT_EQ(tracker.counters().device_errors.load() + tracker.counters().crc_errors.load(), 0u);
  tracker.stop();
}

TEST_F(NdiStreaming, OneBadCrcIsRetriedOnce) {
  NdiTracker& tracker = start();
  ASSERT_TRUE(more_frames(tracker, 3));
  emulator.corrupt_crc(1);
  ASSERT_TRUE(wait_until([&] { return emulator.stats().crc_faults_left == 0; }, 1s));
  ASSERT_TRUE(more_frames(tracker, 3));
  const DeviceCounters& c = tracker.counters();
  EXPECT_EQ(c.crc_errors.load(), 1u);
  EXPECT_EQ(c.retries.load(), 1u);
  EXPECT_EQ(c.timeouts.load(), 0u);
  EXPECT_EQ(tracker.health(), DeviceHealth::kOk);
  tracker.stop();
}

TEST_F(NdiStreaming, PersistentBadCrcRecoversWhenItClears) {
  NdiTracker& tracker = start([](NdiConfig& c) { c.max_consecutive_failures = 1000; });
  ASSERT_TRUE(more_frames(tracker, 2));
  emulator.corrupt_crc(1'000'000);
  ASSERT_TRUE(wait_until([&] { return tracker.health() == DeviceHealth::kRecovering; }, 1s));
  EXPECT_NE(tracker.last_error().find("NDI: TX:0001: reply with a bad CRC"), std::string::npos) << tracker.last_error();
  const std::uint64_t stuck = frames(tracker);
  ASSERT_TRUE(wait_until([&] { return tracker.counters().crc_errors.load() >= 6; }, 1s));
  EXPECT_EQ(frames(tracker), stuck);  // nothing bad was published
  emulator.corrupt_crc(0);
  ASSERT_TRUE(more_frames(tracker, 2));
  EXPECT_EQ(tracker.health(), DeviceHealth::kOk);
  EXPECT_GE(tracker.counters().retries.load(), 3u);
  tracker.stop();
}

TEST_F(NdiStreaming, StallTimesOutThenRecovers) {
  NdiTracker& tracker = start([](NdiConfig& c) { c.reply_timeout = 100ms; });
  ASSERT_TRUE(more_frames(tracker, 2));
  emulator.stall(700ms);
  ASSERT_TRUE(wait_until([&] { return tracker.health() == DeviceHealth::kRecovering; }, 1s));
  EXPECT_EQ(tracker.last_error(), "NDI: TX:0001: no reply within 100 ms");
  ASSERT_TRUE(wait_until([&] { return tracker.health() == DeviceHealth::kOk; }, 2s));
  ASSERT_TRUE(more_frames(tracker, 3));
  EXPECT_GE(tracker.counters().timeouts.load(), 2u);
  EXPECT_GE(tracker.counters().retries.load(), 1u);
  EXPECT_EQ(tracker.counters().crc_errors.load(), 0u);
  EXPECT_GT(emulator.stats().unanswered, 0u);
  tracker.stop();
}

TEST_F(NdiStreaming, GarbageBeforeRepliesIsSkipped) {
  NdiTracker& tracker = start();
  ASSERT_TRUE(more_frames(tracker, 2));
  emulator.garbage(3);  // noise glued to the front of the reply
  ASSERT_TRUE(wait_until([&] { return emulator.stats().garbage_left == 0; }, 1s));
  ASSERT_TRUE(more_frames(tracker, 2));
  EXPECT_EQ(tracker.counters().skipped.load(), 3u);

  emulator.garbage(2, "\x01\x02junk\r");  // noise as a line of its own
  ASSERT_TRUE(wait_until([&] { return emulator.stats().garbage_left == 0; }, 1s));
  ASSERT_TRUE(more_frames(tracker, 2));
  EXPECT_EQ(tracker.counters().skipped.load(), 5u);

  EXPECT_EQ(tracker.counters().crc_errors.load(), 0u);
  EXPECT_EQ(tracker.counters().retries.load(), 0u);
  EXPECT_EQ(tracker.health(), DeviceHealth::kOk);
  tracker.stop();
}

TEST_F(NdiStreaming, DeviceErrorWhileStreamingIsCounted) {
  NdiTracker& tracker = start();
  ASSERT_TRUE(more_frames(tracker, 2));
  emulator.reply_error(0x05, "TX");
  // The counter goes up as the reply is read, the message is set after it: wait for both.
  ASSERT_TRUE(
      wait_until([&] { return tracker.counters().device_errors.load() == 1 && !tracker.last_error().empty(); }, 1s));
  EXPECT_EQ(tracker.last_error(), "NDI: TX:0001: replied ERROR05 (timeout)");
  ASSERT_TRUE(more_frames(tracker, 2));
  EXPECT_EQ(tracker.health(), DeviceHealth::kOk);
  EXPECT_EQ(tracker.counters().retries.load(), 0u);
  tracker.stop();
}

TEST_F(NdiStreaming, SlowRepliesWithinTheTimeoutStillStream) {
  NdiTracker& tracker = start();  // 200 ms reply timeout
  emulator.set_reply_delay(60ms);
  ASSERT_TRUE(more_frames(tracker, 5));
  EXPECT_EQ(tracker.counters().timeouts.load(), 0u);
  EXPECT_EQ(tracker.health(), DeviceHealth::kOk);
  emulator.set_reply_delay(0ms);
  tracker.stop();
}

TEST_F(NdiStreaming, StopSendsTstopAndRestartWorks) {
  NdiTracker& tracker = start();
  ASSERT_TRUE(more_frames(tracker, 2));
  const std::size_t before = emulator.commands().size();
  tracker.stop();
  ASSERT_TRUE(emulator.wait_for_command("TSTOP:", 1s, before));
  EXPECT_FALSE(emulator.tracking());
  TrackerFrame stale;
  EXPECT_TRUE(tracker.latest(stale));  // the last frame stays readable; its time says how old
  tracker.stop();                      // twice is harmless

  tracker.start();
  ASSERT_TRUE(more_frames(tracker, 2));
  TrackerFrame f;
  ASSERT_TRUE(tracker.latest(f));
  EXPECT_GT(f.sequence, stale.sequence);
  EXPECT_THROW(tracker.start(), DeviceError);  // already running
  tracker.stop();
}

// A line that hung up (a USB adapter pulled) cannot be polled back: the driver keeps trying to
// reopen it, never gives up, and stop() does not wait on it.
TEST_F(NdiStreaming, HangUpKeepsRecoveringWithoutCrashOrHang) {
  NdiTracker& tracker = start([](NdiConfig& c) { c.max_consecutive_failures = 8; });
  ASSERT_TRUE(more_frames(tracker, 2));
  emulator.hang_up();
  // Read once per look: the message moves on as the driver retries.
  ASSERT_TRUE(wait_until(
      [&] {
        const std::string error = tracker.last_error();
        return error.find("re-initialising") != std::string::npos && error.find("NDI: open") != std::string::npos;
      },
      2s))
      << tracker.last_error();
  // Still trying, with backoff, 1 s later: not kFailed.
  const auto t_wait = Clock::now();
  ASSERT_TRUE(wait_until([&] { return Clock::now() - t_wait > 1s; }, 2s));
  EXPECT_EQ(tracker.health(), DeviceHealth::kRecovering);
  const auto t0 = Clock::now();
  tracker.stop();
  EXPECT_LT(Clock::now() - t0, 1s);
  EXPECT_EQ(tracker.health(), DeviceHealth::kStopped);
}

// Issue 9, item 10: faults that outlast max_consecutive_failures polls used to stop the driver
// for good (kFailed, no frames until a restart). Now it re-initialises the device with backoff
// and frames come back once the fault clears. Each test prints how long that took.
class NdiRecovery : public NdiStreaming {
 protected:
  // Waits for the fault to have made the driver re-initialise at least once, clears it with
  // `clear`, and returns the time from then to the next published frame (or 10 s).
  double recover_after_clearing(NdiTracker& tracker, const std::function<void()>& clear, const char* what) {
    bool failed = false;
    EXPECT_TRUE(wait_until(
        [&] {
          failed = failed || tracker.health() == DeviceHealth::kFailed;
          return tracker.last_error().find("re-initialising") != std::string::npos;
        },
        5s))
        << tracker.last_error();
    // Well past the 20 failed polls that used to end the driver.
    const auto deep = Clock::now();
    EXPECT_TRUE(wait_until(
        [&] {
          failed = failed || tracker.health() == DeviceHealth::kFailed;
          return Clock::now() - deep > 500ms;
        },
        2s));
    EXPECT_FALSE(failed) << "the driver gave up";
    EXPECT_EQ(tracker.health(), DeviceHealth::kRecovering);
    const std::uint64_t before = frames(tracker);
    clear();
    const auto cleared = Clock::now();
    EXPECT_TRUE(wait_until([&] { return frames(tracker) > before; }, 10s)) << what << ": " << tracker.last_error();
    const double took_s = std::chrono::duration<double>(Clock::now() - cleared).count();
    EXPECT_TRUE(more_frames(tracker, 5));
    EXPECT_EQ(tracker.health(), DeviceHealth::kOk);
    std::printf("[ ndi recovery ] %s: good frames %.0f ms after the fault cleared\n", what, took_s * 1e3);
    return took_s;
  }
};

TEST_F(NdiRecovery, BadCrcsForASecond) {
  NdiTracker& tracker = start();
  ASSERT_TRUE(more_frames(tracker, 2));
  emulator.corrupt_crc(1'000'000);
  const double took_s = recover_after_clearing(
      tracker, [&] { emulator.corrupt_crc(0); }, "bad CRCs");
  EXPECT_LT(took_s, 3.0);  // the next try within backoff_max (1 s) and a bring-up
  EXPECT_GE(tracker.counters().reconnects.load(), 1u);
  // The tools keep their order: tool 1 is still handle 0B's (50, 20, -200) mm.
  TrackerFrame f;
  ASSERT_TRUE(tracker.latest(f));
  EXPECT_NEAR(f.tool[1].position_mm.x(), 50.0, 1e-9);
  EXPECT_EQ(tracker.tool_handles(), (std::vector<int>{0x0A, 0x0B}));
  tracker.stop();
}

TEST_F(NdiRecovery, Error0cToEveryTx) {
  NdiTracker& tracker = start();
  ASSERT_TRUE(more_frames(tracker, 2));
  emulator.reply_error(0x0C, "TX", 1'000'000);
  recover_after_clearing(
      tracker, [&] { emulator.reply_error(0x0C, "TX", 0); }, "ERROR0C to TX");
  EXPECT_GE(tracker.counters().reconnects.load(), 1u);
  tracker.stop();
}

TEST_F(NdiRecovery, ALongSilence) {
  // 50 ms replies: 20 failed polls (each a timeout and a retry) took 2 s, and the driver gave up.
  NdiTracker& tracker = start([](NdiConfig& c) { c.reply_timeout = 50ms; });
  ASSERT_TRUE(more_frames(tracker, 2));
  emulator.stall(1h);
  const auto stalled = Clock::now();
  const double took_s = recover_after_clearing(
      tracker,
      [&] {
        ASSERT_TRUE(wait_until([&] { return Clock::now() - stalled > 3s; }, 5s));
        emulator.stall(0ms);
      },
      "3 s silence");
  EXPECT_LT(took_s, 3.0);
  tracker.stop();
}

// The device power-cycled (or reset itself): back at 9600, not initialised, tools disabled. The
// driver finds it at 9600, initialises it and enables the tools again.
TEST_F(NdiRecovery, ADeviceThatPowerCycled) {
  NdiTracker& tracker = start([](NdiConfig& c) { c.recover_after = 300ms; });
  ASSERT_TRUE(more_frames(tracker, 2));
  const std::size_t before = emulator.commands().size();
  const std::uint64_t frames_before = frames(tracker);
  emulator.power_cycle();
  const auto cycled = Clock::now();
  ASSERT_TRUE(wait_until([&] { return frames(tracker) > frames_before + 1; }, 10s)) << tracker.last_error();
  std::printf("[ ndi recovery ] power cycle: good frames %.0f ms after it\n",
              std::chrono::duration<double, std::milli>(Clock::now() - cycled).count());
  ASSERT_TRUE(more_frames(tracker, 3));
  EXPECT_EQ(tracker.health(), DeviceHealth::kOk);
  EXPECT_EQ(emulator.baud(), 115200u);
  const auto log = emulator.commands();
  std::vector<std::string> after;
  for (std::size_t i = before; i < log.size(); ++i)
    if (log[i].text != "TX:0001") after.push_back(log[i].text);
  const std::vector<std::string> expected = {"VER:4",    "INIT:",    "COMM:50000", "PHSR:01", "PHSR:02",
                                             "PINIT:0A", "PINIT:0B", "PHSR:02",    "PHSR:03", "PENA:0AD",
                                             "PENA:0BD", "PHSR:04",  "TSTART:"};
  EXPECT_EQ(after, expected);
  EXPECT_EQ(tracker.counters().reconnects.load(), 1u);
  tracker.stop();
}

// stop() while the driver re-initialises a device that takes its time to reset: it does not sit
// out the reset's slow timeout.
TEST(NdiTracker, StopCutsARecoveryShort) {
  NdiEmulatorConfig ec;
  ec.reset_time = 30s;
  NdiEmulator emulator(ec);
  NdiConfig config = config_for(emulator);
  config.slow_reply_timeout = 10s;
  NdiTracker tracker(config);
  tracker.start();
  ASSERT_TRUE(more_frames(tracker, 2));
  const std::size_t before = emulator.commands().size();
  emulator.reply_error(0x0C, "TX", 1'000'000);  // polling is refused: re-initialise, which resets it
  ASSERT_TRUE(emulator.wait_for_command("RESET ", 5s, before));
  const auto t0 = Clock::now();
  tracker.stop();
  const auto took = Clock::now() - t0;
  // TSTOP: and COMM:00000 still get their 200 ms each; the 10 s wait for the RESET does not.
  EXPECT_LT(took, 2s) << std::chrono::duration<double>(took).count() << " s";
  EXPECT_EQ(tracker.health(), DeviceHealth::kStopped);
}

}  // namespace
}  // namespace softarm::hardware
