// IgtlTracker against the in-process PLUS-like server on 127.0.0.1: poses in mm / quaternions
// mapped by transform name to FMA order, every transform sent giving exactly one frame, unknown
// messages and bad CRCs read past without losing step, staleness for a missing tool and for a
// stalled server, reconnects after a dropped or silent connection, start-up errors, prompt stop,
// and a latest() that never allocates.
#include "hardware/igtl_tracker.hpp"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <atomic>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <iterator>
#include <memory>
#include <new>
#include <optional>
#include <string>
#include <thread>

#include "hardware/igtl_emulator.hpp"

#include "tests/allocation_counter.hpp"
#include "tests/hardware/driver_support.hpp"

namespace softarm::hardware {
namespace {

using testing::t_allocations;

using namespace std::chrono_literals;

using testing::closed_port;
using testing::FullBacklogListener;
using testing::start_error;
using testing::wait_until;

// The emulator serves "Tip2ToTracker" first; the tracker wants "Tip1ToTracker" as FMA 0, so
// tracker tool i is emulator tool 1 - i.
ToolPose emulator_pose(int tool) {
  ToolPose pose;
  pose.status = ToolStatus::kOk;
  if (tool == 0) {
    pose.position_mm = Eigen::Vector3d(-55.0, 20.0, 280.5);
    pose.rotation = Eigen::Quaterniond(Eigen::AngleAxisd(1.1, Eigen::Vector3d(1.0, 1.0, 0.0).normalized()));
  } else {
    pose.position_mm = Eigen::Vector3d(12.5, -40.25, 310.0);
    pose.rotation = Eigen::Quaterniond(Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitZ()));
  }
  return pose;
}

ToolPose expected_tracker_pose(int tracker_tool) { return emulator_pose(1 - tracker_tool); }

// Float32 on the wire: ~1e-5 mm at 300 mm, ~1e-7 rad.
bool pose_matches(const ToolPose& got, const ToolPose& want) {
  return (got.position_mm - want.position_mm).norm() < 1e-4 && got.rotation.angularDistance(want.rotation) < 1e-5;
}

bool all_ok(const TrackerFrame& frame) {
  for (int i = 0; i < frame.tools; ++i) {
    if (frame.tool[i].status != ToolStatus::kOk) return false;
  }
  return frame.tools > 0;
}

class IgtlTrackerTest : public ::testing::Test {
 protected:
  void SetUp() override { start_emulator(IgtlEmulatorConfig{}); }

  void start_emulator(IgtlEmulatorConfig config) {
    config.tools = {"Tip2ToTracker", "Tip1ToTracker"};
    emulator_ = std::make_unique<IgtlEmulator>(
        config, [](int tool, double) -> std::optional<ToolPose> { return emulator_pose(tool); });
    emulator_->start();
  }

  IgtlConfig tracker_config() const {
    IgtlConfig config;
    config.host = "127.0.0.1";
    config.port = emulator_->port();
    config.tools = {"Tip1ToTracker", "Tip2ToTracker"};
    config.staleness = 100ms;
    config.connect_timeout = 500ms;
    config.idle_timeout = 1000ms;
    config.poll = 10ms;
    config.backoff_min = 100ms;
    config.backoff_max = 400ms;
    return config;
  }

  static TrackerFrame frame_of(IgtlTracker& tracker) {
    TrackerFrame frame;
    tracker.latest(frame);
    return frame;
  }

  static bool streaming(IgtlTracker& tracker) {
    TrackerFrame frame;
    return tracker.latest(frame) && all_ok(frame);
  }

  // Every transform the emulator sent produced exactly one frame (checked while it is quiet).
  void expect_one_frame_per_transform(IgtlTracker& tracker) {
    emulator_->stall_for(300ms);
    EXPECT_TRUE(wait_until([&] { return tracker.counters().frames.load() == emulator_->transforms_sent(); }, 250ms))
        << tracker.counters().frames.load() << " frames for " << emulator_->transforms_sent() << " transforms";
  }

  std::unique_ptr<IgtlEmulator> emulator_;
};

TEST_F(IgtlTrackerTest, PosesArriveInMillimetresAndQuaternionsInFmaOrder) {
  IgtlTracker tracker(tracker_config());
  EXPECT_EQ(tracker.health(), DeviceHealth::kStopped);
  TrackerFrame frame;
  EXPECT_FALSE(tracker.latest(frame));
  tracker.start();
  ASSERT_TRUE(wait_until([&] { return streaming(tracker); }));
  frame = frame_of(tracker);
  EXPECT_EQ(frame.tools, 2);
  for (int i = 0; i < 2; ++i) {
    EXPECT_TRUE(pose_matches(frame.tool[i], expected_tracker_pose(i)))
        << "tool " << i << " at " << frame.tool[i].position_mm.transpose();
    EXPECT_EQ(frame.tool[i].rms_mm, 0.0);
  }
  EXPECT_EQ(frame.device_frame, 0u);
  EXPECT_LT(SteadyClock::now() - frame.received, 250ms);  // just received (not a left-over frame)
  EXPECT_EQ(tracker.health(), DeviceHealth::kOk);
  EXPECT_EQ(tracker.name(), "igtl");

  // Frames keep coming, in sequence, and each transform makes one.
  const std::uint64_t before = frame.sequence;
  ASSERT_TRUE(wait_until([&] { return frame_of(tracker).sequence >= before + 10; }));
  expect_one_frame_per_transform(tracker);
  EXPECT_EQ(frame_of(tracker).sequence, tracker.counters().frames.load());
  EXPECT_EQ(tracker.counters().skipped.load(), 0u);  // STATUS keep-alives are not "skipped"
  EXPECT_EQ(tracker.counters().crc_errors.load(), 0u);
  EXPECT_EQ(tracker.counters().reconnects.load(), 0u);
  tracker.stop();
  EXPECT_EQ(tracker.health(), DeviceHealth::kStopped);
}

TEST_F(IgtlTrackerTest, UnknownMessagesAreSkippedAndTheStreamStaysInStep) {
  IgtlTracker tracker(tracker_config());
  tracker.start();
  ASSERT_TRUE(wait_until([&] { return streaming(tracker); }));
  emulator_->set_unknown_messages(true);
  // Every frame seen meanwhile has the true poses: nothing was misread as a TRANSFORM (the
  // POSITION message carries a configured name, the extra TRANSFORM another one).
  bool all_true = true;
  ASSERT_TRUE(wait_until([&] {
    const TrackerFrame frame = frame_of(tracker);
    for (int i = 0; i < 2; ++i) all_true = all_true && pose_matches(frame.tool[i], expected_tracker_pose(i));
    return emulator_->unknown_sent() >= 40;
  }));
  emulator_->set_unknown_messages(false);
  EXPECT_TRUE(all_true);
  expect_one_frame_per_transform(tracker);
  EXPECT_EQ(tracker.counters().skipped.load(), emulator_->unknown_sent());
  EXPECT_EQ(tracker.counters().reconnects.load(), 0u);
  EXPECT_EQ(emulator_->connections(), 1u);
  ASSERT_TRUE(wait_until([&] { return streaming(tracker); }));
  for (int i = 0; i < 2; ++i) EXPECT_TRUE(pose_matches(frame_of(tracker).tool[i], expected_tracker_pose(i)));
}

TEST_F(IgtlTrackerTest, MissingToolTurnsMissingAfterTheStalenessTimeout) {
  IgtlTracker tracker(tracker_config());
  tracker.start();
  ASSERT_TRUE(wait_until([&] { return streaming(tracker); }));
  emulator_->set_tool_missing(0, true);  // "Tip2ToTracker": tracker tool 1
  ASSERT_TRUE(wait_until([&] { return frame_of(tracker).tool[1].status == ToolStatus::kMissing; }));
  const auto missing_at = SteadyClock::now();
  const auto gap = missing_at - emulator_->last_sent(0);
  EXPECT_GE(gap, 95ms);   // the staleness timeout, less the send-to-receive skew
  EXPECT_LE(gap, 600ms);  // ... plus polling and scheduling on a busy machine
  // The other tool streams on, and frames report tool 1 missing with its newest pose.
  const std::uint64_t sequence = frame_of(tracker).sequence;
  ASSERT_TRUE(wait_until([&] { return frame_of(tracker).sequence >= sequence + 3; }));
  TrackerFrame frame = frame_of(tracker);
  EXPECT_EQ(frame.tool[0].status, ToolStatus::kOk);
  EXPECT_TRUE(pose_matches(frame.tool[0], expected_tracker_pose(0)));
  EXPECT_EQ(frame.tool[1].status, ToolStatus::kMissing);
  EXPECT_TRUE(pose_matches(frame.tool[1], expected_tracker_pose(1)));
  EXPECT_EQ(tracker.health(), DeviceHealth::kOk);

  emulator_->set_tool_missing(0, false);
  ASSERT_TRUE(wait_until([&] { return streaming(tracker); }));
}

TEST_F(IgtlTrackerTest, StalledServerLeavesTheLastFrameWithEveryToolStale) {
  IgtlTracker tracker(tracker_config());
  tracker.start();
  ASSERT_TRUE(wait_until([&] { return streaming(tracker); }));
  emulator_->stall_for(500ms);
  const auto stalled_at = SteadyClock::now();
  ASSERT_TRUE(wait_until(
      [&] {
        const TrackerFrame frame = frame_of(tracker);
        return frame.tool[0].status == ToolStatus::kMissing && frame.tool[1].status == ToolStatus::kMissing;
      },
      400ms));
  EXPECT_GE(SteadyClock::now() - stalled_at, 70ms);  // not before the staleness timeout
  const TrackerFrame stale = frame_of(tracker);
  EXPECT_GE(SteadyClock::now() - stale.received, 100ms);
  EXPECT_EQ(tracker.health(), DeviceHealth::kOk);  // the link is up, the server silent

  ASSERT_TRUE(wait_until([&] { return streaming(tracker); }, 2000ms));
  EXPECT_GT(frame_of(tracker).sequence, stale.sequence);
  EXPECT_GE(SteadyClock::now() - stalled_at, 500ms);
  EXPECT_EQ(tracker.counters().reconnects.load(), 0u);
  EXPECT_EQ(tracker.counters().timeouts.load(), 0u);
  EXPECT_EQ(emulator_->connections(), 1u);
}

TEST_F(IgtlTrackerTest, SilenceLongerThanTheIdleTimeoutReconnects) {
  IgtlConfig config = tracker_config();
  config.idle_timeout = 250ms;
  IgtlTracker tracker(config);
  tracker.start();
  ASSERT_TRUE(wait_until([&] { return streaming(tracker); }));
  emulator_->stall_for(700ms);
  ASSERT_TRUE(wait_until([&] { return tracker.counters().timeouts.load() >= 1; }, 1000ms));
  EXPECT_NE(tracker.last_error().find("no data for 250 ms"), std::string::npos) << tracker.last_error();
  ASSERT_TRUE(wait_until(
      [&] {
        return tracker.counters().reconnects.load() >= 1 && tracker.health() == DeviceHealth::kOk && streaming(tracker);
      },
      3000ms));
  EXPECT_GE(emulator_->connections(), 2u);
}

TEST_F(IgtlTrackerTest, KeepAlivesHoldAConnectionWithNoToolInView) {
  emulator_->stop();
  IgtlEmulatorConfig emulator_config;
  emulator_config.keepalive = 100ms;
  start_emulator(emulator_config);
  IgtlConfig config = tracker_config();
  config.idle_timeout = 250ms;
  IgtlTracker tracker(config);
  tracker.start();
  ASSERT_TRUE(wait_until([&] { return streaming(tracker); }));
  emulator_->set_tool_missing(0, true);
  emulator_->set_tool_missing(1, true);
  const std::uint64_t status = emulator_->status_sent();
  ASSERT_TRUE(wait_until([&] { return emulator_->status_sent() >= status + 6; }));  // ~600 ms
  const TrackerFrame frame = frame_of(tracker);
  EXPECT_EQ(frame.tool[0].status, ToolStatus::kMissing);
  EXPECT_EQ(frame.tool[1].status, ToolStatus::kMissing);
  EXPECT_EQ(tracker.counters().timeouts.load(), 0u);
  EXPECT_EQ(tracker.counters().reconnects.load(), 0u);
  EXPECT_EQ(tracker.counters().skipped.load(), 0u);
  EXPECT_EQ(tracker.health(), DeviceHealth::kOk);
}

TEST_F(IgtlTrackerTest, DroppedConnectionRecoversAndIsCounted) {
  IgtlTracker tracker(tracker_config());
  tracker.start();
  ASSERT_TRUE(wait_until([&] { return streaming(tracker); }));
  const std::uint64_t sequence = frame_of(tracker).sequence;
  emulator_->drop_connection();
  // backoff_min = 100 ms before the first reconnect attempt.
  ASSERT_TRUE(wait_until([&] { return tracker.health() == DeviceHealth::kRecovering; }, 500ms));
  EXPECT_NE(tracker.last_error().find("closed by the server"), std::string::npos) << tracker.last_error();
  ASSERT_TRUE(wait_until(
      [&] {
        return tracker.health() == DeviceHealth::kOk && streaming(tracker) && frame_of(tracker).sequence > sequence + 2;
      },
      3000ms));
  EXPECT_EQ(tracker.counters().reconnects.load(), 1u);
  EXPECT_EQ(emulator_->connections(), 2u);
  for (int i = 0; i < 2; ++i) EXPECT_TRUE(pose_matches(frame_of(tracker).tool[i], expected_tracker_pose(i)));
}

// Found by the igtl fuzz target (it ran out of descriptors): igtl 1.11's CloseSocket() only
// shuts a socket down, so every connection the driver dropped kept its descriptor.
TEST_F(IgtlTrackerTest, ReconnectsLeaveNoDescriptorBehind) {
  const auto open_descriptors = [] {
    return std::distance(std::filesystem::directory_iterator("/proc/self/fd"), std::filesystem::directory_iterator{});
  };
  IgtlConfig config = tracker_config();
  config.backoff_min = 1ms;
  config.backoff_max = 1ms;
  IgtlTracker tracker(config);
  tracker.start();
  ASSERT_TRUE(wait_until([&] { return streaming(tracker); }));
  const auto before = open_descriptors();
  constexpr std::uint64_t kDrops = 20;
  for (std::uint64_t i = 1; i <= kDrops; ++i) {
    emulator_->drop_connection();
    // Streaming again on the emulator's next connection (a drop asked for before it accepted
    // would be forgotten).
    ASSERT_TRUE(wait_until(
        [&] {
          return tracker.counters().reconnects.load() >= i && emulator_->connections() >= i + 1 && streaming(tracker);
        },
        3000ms))
        << i;
  }
  // One connection is open before and after; the emulator's side of each is closed too.
  EXPECT_LE(open_descriptors(), before + 2);
  tracker.stop();
  EXPECT_LE(open_descriptors(), before);
}

TEST_F(IgtlTrackerTest, BadCrcIsSkippedAndCounted) {
  IgtlTracker tracker(tracker_config());
  tracker.start();
  ASSERT_TRUE(wait_until([&] { return streaming(tracker); }));
  emulator_->corrupt_next(3);
  // A corrupted TX byte would show as a wrong position if the message were used.
  bool all_true = true;
  ASSERT_TRUE(wait_until([&] {
    const TrackerFrame frame = frame_of(tracker);
    for (int i = 0; i < 2; ++i) all_true = all_true && pose_matches(frame.tool[i], expected_tracker_pose(i));
    return emulator_->corrupted_sent() == 3;
  }));
  expect_one_frame_per_transform(tracker);
  EXPECT_TRUE(all_true);
  EXPECT_EQ(tracker.counters().crc_errors.load(), 3u);
  EXPECT_EQ(tracker.counters().skipped.load(), 0u);
  EXPECT_EQ(tracker.counters().reconnects.load(), 0u);
  EXPECT_NE(tracker.last_error().find("bad CRC"), std::string::npos) << tracker.last_error();
}

TEST_F(IgtlTrackerTest, StartAgainstAClosedPortThrowsNamingHostAndPort) {
  IgtlConfig config = tracker_config();
  config.port = closed_port();
  IgtlTracker tracker(config);
  const std::string message = start_error(tracker);
  EXPECT_NE(message.find("127.0.0.1:" + std::to_string(config.port)), std::string::npos) << message;
  EXPECT_NE(message.find("refused"), std::string::npos) << message;
  EXPECT_EQ(tracker.health(), DeviceHealth::kStopped);
  TrackerFrame frame;
  EXPECT_FALSE(tracker.latest(frame));
  tracker.stop();  // harmless after a failed start
}

TEST_F(IgtlTrackerTest, StartGivesUpAfterTheConnectTimeout) {
  const FullBacklogListener listener;  // connect() neither succeeds nor fails
  ASSERT_TRUE(listener.ok());
  IgtlConfig config = tracker_config();
  config.port = listener.port();
  config.connect_timeout = 300ms;
  IgtlTracker tracker(config);
  const auto began = SteadyClock::now();
  const std::string message = start_error(tracker);
  const auto took = SteadyClock::now() - began;
  EXPECT_NE(message.find("127.0.0.1:" + std::to_string(config.port)), std::string::npos) << message;
  EXPECT_NE(message.find("timed out after 300 ms"), std::string::npos) << message;
  EXPECT_GE(took, 290ms);
  EXPECT_LT(took, 900ms);  // the kernel would retry its SYN for minutes
}

TEST_F(IgtlTrackerTest, StopIsPromptWhileStreamingAndWhileReconnecting) {
  IgtlConfig config = tracker_config();
  config.backoff_min = 1000ms;  // a stop() that waited out the backoff would show
  config.backoff_max = 4000ms;
  IgtlTracker tracker(config);
  tracker.start();
  ASSERT_TRUE(wait_until([&] { return streaming(tracker); }));
  auto began = SteadyClock::now();
  tracker.stop();
  EXPECT_LT(SteadyClock::now() - began, 800ms);  // about `poll` (10 ms), on a busy machine
  EXPECT_EQ(tracker.health(), DeviceHealth::kStopped);

  // Restartable: the emulator takes the next connection.
  const std::uint64_t frames = tracker.counters().frames.load();
  tracker.start();
  ASSERT_TRUE(wait_until([&] { return tracker.counters().frames.load() > frames + 2; }));
  EXPECT_EQ(emulator_->connections(), 2u);

  emulator_->stop();
  ASSERT_TRUE(wait_until([&] { return tracker.health() == DeviceHealth::kRecovering; }, 500ms));
  began = SteadyClock::now();
  tracker.stop();
  EXPECT_LT(SteadyClock::now() - began, 800ms);  // did not wait out the 1000 ms backoff
}

TEST_F(IgtlTrackerTest, LatestNeverAllocates) {
  IgtlTracker tracker(tracker_config());
  tracker.start();
  ASSERT_TRUE(wait_until([&] { return streaming(tracker); }));
  TrackerFrame frame;
  const long before = t_allocations;
  bool got = true;
  for (int i = 0; i < 2000; ++i) {
    got = tracker.latest(frame) && got;
    (void)tracker.health();
    (void)tracker.counters().frames.load();
  }
  EXPECT_EQ(t_allocations, before);
  EXPECT_TRUE(got);
}

TEST(IgtlTrackerConfig, RejectsUnusableConfigurations) {
  const auto make = [](auto change) {
    IgtlConfig config;
    config.tools = {"Tip1ToTracker"};
    change(config);
    IgtlTracker tracker(config);
  };
  EXPECT_NO_THROW(make([](IgtlConfig&) {}));
  EXPECT_THROW(make([](IgtlConfig& c) { c.tools.clear(); }), DeviceError);
  EXPECT_THROW(make([](IgtlConfig& c) { c.tools = {"A", "B", "C", "D", "E"}; }), DeviceError);
  EXPECT_THROW(make([](IgtlConfig& c) { c.tools = {"ThisNameIsLongerThan20"}; }), DeviceError);
  EXPECT_THROW(make([](IgtlConfig& c) { c.tools = {"Tip", "Tip"}; }), DeviceError);
  EXPECT_THROW(make([](IgtlConfig& c) { c.staleness = 0ms; }), DeviceError);
  EXPECT_THROW(make([](IgtlConfig& c) { c.backoff_max = 10ms; }), DeviceError);
  EXPECT_THROW(make([](IgtlConfig& c) { c.port = 0; }), DeviceError);
}

}  // namespace
}  // namespace softarm::hardware
