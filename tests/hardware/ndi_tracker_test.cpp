// The NDI driver against the emulator over a real pseudo-terminal: the start-up sequence (incl.
// the baud switch and the reset paths), 40 Hz frames carrying the emulator's poses, MISSING and
// out-of-volume tools, and every fault the emulator injects: bad CRCs, stalls, garbage, ERRORxx,
// slow replies and a hang-up. Every wait has a deadline and waits for a condition.
#include "hardware/ndi_tracker.hpp"

#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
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
  config.baud_switch_delay = 5ms;
  config.soft_reset = true;  // a pseudo-terminal carries no break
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
  EXPECT_EQ(ask("PHSR:0" "0" "\r"), "ERROR04");            // CRC form without a CRC
  EXPECT_EQ(ask("INIT:0000\r"), "ERROR04");                 // wrong CRC
  EXPECT_EQ(ask(ndi::frame_command("PHSR:00")), "ERROR10"); // before INIT
  EXPECT_EQ(ask("INIT \r"), "OKAY");                        // plain form
  EXPECT_EQ(ask(ndi::frame_command("TX:0001")), "ERROR0C"); // TX before TSTART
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
  const std::vector<std::string> expected = {"INIT:",    "COMM:50000", "PHSR:01",  "PHF:0C",
                                             "PHSR:02",  "PINIT:0A",   "PINIT:0B", "PHSR:02",
                                             "PHSR:03",  "PENA:0AD",   "PENA:0BD", "PHSR:04",
                                             "TSTART:",  "TX:0001"};
  ASSERT_GE(log.size(), expected.size() + 1);
  const auto all = texts(log);
  EXPECT_EQ(std::vector<std::string>(all.begin(), all.begin() + static_cast<long>(expected.size())), expected);
  // INIT and COMM at the power-up rate, everything after COMM's OKAY at the new one.
  EXPECT_EQ(log[0].baud, 9600u);
  EXPECT_EQ(log[1].baud, 9600u);
  for (std::size_t i = 2; i < log.size(); ++i) EXPECT_EQ(log[i].baud, 115200u) << log[i].text;
  EXPECT_EQ(all.back(), "TSTOP:");
  for (std::size_t i = expected.size(); i + 1 < all.size(); ++i) EXPECT_EQ(all[i], "TX:0001");
}

TEST(NdiTracker, FastRateSendsComm6) {
  NdiEmulator emulator;
  NdiConfig config = config_for(emulator);
  config.baud = 921600;
  NdiTracker tracker(config);
  tracker.start();
  ASSERT_TRUE(emulator.wait_for_command("TX:0001", 1s));
  tracker.stop();
  const auto log = emulator.commands();
  ASSERT_GE(log.size(), 3u);
  EXPECT_EQ(log[1].text, "COMM:60000");
  EXPECT_EQ(log[2].baud, 921600u);
  EXPECT_EQ(emulator.baud(), 921600u);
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
  ASSERT_TRUE(frame_where(tracker, [](const TrackerFrame&) { return true; }, f));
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
  ASSERT_GE(all.size(), 4u);
  EXPECT_EQ(all[0], "INIT:");   // ERROR0C: still tracking
  EXPECT_EQ(all[1], "RESET ");  // the plain form
  EXPECT_EQ(all[2], "INIT:");
  EXPECT_EQ(all[3], "COMM:50000");
  EXPECT_EQ(tracker.counters().device_errors.load(), 1u);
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
  EXPECT_EQ(texts(emulator.commands()), (std::vector<std::string>{"INIT:", "RESET ", "INIT:"}));
}

TEST(NdiTracker, SilentDeviceFailsStartWithTheTimeout) {
  NdiEmulator emulator;
  emulator.stall(10s);
  NdiConfig config = config_for(emulator);
  config.slow_reply_timeout = 100ms;
  NdiTracker tracker(config);
  const auto t0 = Clock::now();
  EXPECT_EQ(start_error(tracker), "NDI: INIT: no reply within 100 ms; reset by soft RESET: no reply within 100 ms");
  // INIT: twice (one retry), then RESET: bounded by the timeouts.
  EXPECT_LT(Clock::now() - t0, 1s);
  EXPECT_EQ(tracker.counters().timeouts.load(), 3u);
  EXPECT_EQ(tracker.counters().retries.load(), 1u);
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
  ASSERT_TRUE(frame_where(tracker, [](const TrackerFrame&) { return true; }, first));

  // Rate: frames published over one second of wall time.
  const std::uint64_t n0 = frames(tracker);
  const auto t0 = Clock::now();
  ASSERT_TRUE(wait_until([&] { return Clock::now() - t0 >= 1s; }, 2s));
  const double rate = static_cast<double>(frames(tracker) - n0) /
                      std::chrono::duration<double>(Clock::now() - t0).count();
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
  const double device_rate = (f.device_frame - first.device_frame) /
                             std::chrono::duration<double>(f.received - first.received).count();
  EXPECT_GE(device_rate, 25.0);
  EXPECT_LE(device_rate, 55.0);

  EXPECT_EQ(f.tools, 2);
  EXPECT_EQ(f.tool[0].status, ToolStatus::kOk);
  EXPECT_NEAR((f.tool[0].position_mm - fixed_mm).norm(), 0.0, 0.01);  // 0.01 mm on the wire
  EXPECT_LT(f.tool[0].rotation.angularDistance(fixed_rot), 5e-4);      // 1e-4 per component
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
  ASSERT_TRUE(frame_where(tracker, [](const TrackerFrame& x) { return x.tool[1].status == ToolStatus::kMissing; }, f));
  EXPECT_EQ(f.tool[0].status, ToolStatus::kOk);

  emulator.set_out_of_volume(0, true);
  ASSERT_TRUE(frame_where(tracker, [](const TrackerFrame& x) { return x.tool[0].status == ToolStatus::kOutOfVolume; }, f));
  EXPECT_NEAR(f.tool[0].position_mm.z(), -200.0, 1e-9);  // the pose is still reported
  EXPECT_EQ(f.tool[1].status, ToolStatus::kMissing);

  emulator.clear_faults();
  ASSERT_TRUE(frame_where(tracker, [](const TrackerFrame& x) {
    return x.tool[0].status == ToolStatus::kOk && x.tool[1].status == ToolStatus::kOk;
  }, f));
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
  EXPECT_NE(tracker.last_error().find("NDI: TX:0001: reply with a bad CRC"), std::string::npos)
      << tracker.last_error();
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
  ASSERT_TRUE(wait_until([&] { return tracker.counters().device_errors.load() == 1; }, 1s));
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

TEST_F(NdiStreaming, HangUpFailsWithoutCrashOrHang) {
  NdiTracker& tracker = start([](NdiConfig& c) { c.max_consecutive_failures = 8; });
  ASSERT_TRUE(more_frames(tracker, 2));
  emulator.hang_up();
  bool saw_recovering = false;
  ASSERT_TRUE(wait_until([&] {
    saw_recovering = saw_recovering || tracker.health() == DeviceHealth::kRecovering;
    return tracker.health() == DeviceHealth::kFailed;
  }, 2s));
  EXPECT_TRUE(saw_recovering);
  EXPECT_NE(tracker.last_error().find("I/O error"), std::string::npos) << tracker.last_error();
  EXPECT_NE(tracker.last_error().find("gave up"), std::string::npos) << tracker.last_error();
  const auto t0 = Clock::now();
  tracker.stop();
  EXPECT_LT(Clock::now() - t0, 1s);
  EXPECT_EQ(tracker.health(), DeviceHealth::kStopped);
}

}  // namespace
}  // namespace softarm::hardware
