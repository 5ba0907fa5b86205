// The real-time loop on the simulated plant, sped up: commands reach the controller, the tip
// converges, every sample of a trial reaches the sink with seq contiguous, e-stop vents.
#include "server/control_loop.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <iterator>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "control/presets.hpp"
#include "control/workspace.hpp"
#include "hardware/sim_plant.hpp"
#include "tests/allocation_counter.hpp"
#include "tests/closed_loop/reach_support.hpp"

namespace softarm::server {
namespace {

using namespace std::chrono_literals;

struct RecordingSink final : SampleSink {
  bool push(std::int64_t trial_id, const control::Sample& s) noexcept override {
    if (refuse) return false;
    trial_ids.push_back(trial_id);  // the test reserves capacity: no allocation in the loop
    seqs.push_back(s.seq);
    return true;
  }
  std::vector<std::int64_t> trial_ids;
  std::vector<std::int64_t> seqs;
  bool refuse = false;
};

std::unique_ptr<ControlLoop> make_loop(const char* preset_name, SampleSink* sink, double time_scale) {
  const control::Preset preset = *control::find_preset(preset_name);
  auto plant = std::make_unique<hardware::SimPlant>(preset.plant, hardware::Seconds(preset.control_period_s));
  hardware::SimPlant* sim = plant.get();
  return std::make_unique<ControlLoop>(preset, std::move(plant), sim, sink,
                                       LoopOptions{time_scale, true, std::nullopt});
}

// The simulated plant with the status of each read decided by the test (tracker(): the status
// the simulated tracker gave, returned as it is or replaced).
class TestTrackerPlant : public hardware::Plant {
 public:
  TestTrackerPlant(std::unique_ptr<hardware::SimPlant> sim, std::string kind)
      : sim_(std::move(sim)), kind_(std::move(kind)) {}
  void activate() override { sim_->activate(); }
  void deactivate() noexcept override { sim_->deactivate(); }
  hardware::PlantStatus read(hardware::Seconds now, hardware::Seconds period,
                             control::Measurement& out) noexcept override {
    return tracker(sim_->read(now, period, out));
  }
  hardware::PlantStatus write(hardware::Seconds now, hardware::Seconds period,
                              const control::Command& cmd) noexcept override {
    return sim_->write(now, period, cmd);
  }
  std::string name() const override { return kind_ + " " + sim_->name(); }

 private:
  virtual hardware::PlantStatus tracker(hardware::PlantStatus status) noexcept = 0;
  std::unique_ptr<hardware::SimPlant> sim_;
  std::string kind_;
};

// The tracker can be made to fail, for as long as the test says.
class FailingPlant final : public TestTrackerPlant {
 public:
  explicit FailingPlant(std::unique_ptr<hardware::SimPlant> sim) : TestTrackerPlant(std::move(sim), "failing") {}
  std::atomic<bool> failing{false};

 private:
  hardware::PlantStatus tracker(hardware::PlantStatus status) noexcept override {
    return failing.load() ? hardware::PlantStatus::kFault : status;
  }
};

// The tracker goes stale every other tick: a hold and a hold-ended event each tick, as fast as
// the loop runs.
class FlappingPlant final : public TestTrackerPlant {
 public:
  explicit FlappingPlant(std::unique_ptr<hardware::SimPlant> sim) : TestTrackerPlant(std::move(sim), "flapping") {}

 private:
  hardware::PlantStatus tracker(hardware::PlantStatus status) noexcept override {
    stale_ = !stale_;
    return stale_ ? hardware::PlantStatus::kStale : status;
  }
  bool stale_ = false;
};

template <typename Pred>
bool wait_for(ControlLoop& loop, Pred pred, std::chrono::milliseconds timeout) {
  const auto end = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < end) {
    if (pred(loop.state())) return true;
    std::this_thread::sleep_for(2ms);
  }
  return false;
}

TEST(ControlLoop, TrialReachesTargetAndEverySampleReachesTheSink) {
  RecordingSink sink;
  sink.trial_ids.reserve(1 << 20);
  sink.seqs.reserve(1 << 20);
  auto loop = make_loop("fma-1", &sink, 5.0);  // 5x faster than real time
  loop->start();
  const control::Preset& preset = loop->preset();
  const control::Vec3 target = testing::model_tip(preset, 0.8, 0.3);
  const control::Reach reach = control::reach(preset, target);
  LoopCommand start;
  start.kind = LoopCommand::Kind::kTrialStart;
  start.trial_id = 7;
  start.vec = target;
  start.joints = reach.joints;
  start.has_joints = true;
  start.duration_s = 6.0;  // sim seconds
  start.reset = true;
  ASSERT_TRUE(loop->send(start));
  LoopEvent event;
  bool ended = false;
  const auto deadline = std::chrono::steady_clock::now() + 10s;
  while (!ended && std::chrono::steady_clock::now() < deadline) {
    while (loop->next_event(event)) ended |= event.kind == LoopEvent::Kind::kTrialEnded && event.trial_id == 7;
    std::this_thread::sleep_for(5ms);
  }
  const LoopState state = loop->state();
  loop->stop();
  ASSERT_TRUE(ended);
  EXPECT_EQ(event.code, static_cast<int>(TrialOutcome::kCompleted));
  // The wall-clock time of its ticks: 6 sim seconds at 5x take 1.2 s, a loaded machine more.
  EXPECT_GT(event.wall_s, 1.15);
  EXPECT_LT(event.wall_s, 6.0);
  // 6 s at 1 kHz, seq 0..5999 without gaps, all tagged with the trial
  ASSERT_EQ(sink.seqs.size(), 6000u);
  for (std::size_t i = 0; i < sink.seqs.size(); ++i) {
    ASSERT_EQ(sink.seqs[i], static_cast<std::int64_t>(i));
    ASSERT_EQ(sink.trial_ids[i], 7);
  }
  EXPECT_LT(testing::regulated_error(preset, state.sample.true_tip_m, target), 1e-3);
  EXPECT_EQ(state.trial_id, -1);
  EXPECT_EQ(state.sample.mode, control::Mode::kIdle);
}

TEST(ControlLoop, EstopVentsAndStopsTheTrialUntilReset) {
  RecordingSink sink;
  sink.trial_ids.reserve(1 << 20);
  sink.seqs.reserve(1 << 20);
  auto loop = make_loop("fma-1", &sink, 4.0);
  loop->start();
  LoopCommand target;
  target.kind = LoopCommand::Kind::kTarget;
  target.vec = testing::model_tip(loop->preset(), 0.8, 0.0);
  target.joints = control::reach(loop->preset(), target.vec).joints;
  target.has_joints = true;
  loop->send(target);
  LoopCommand start;
  start.kind = LoopCommand::Kind::kTrialStart;
  start.trial_id = 1;
  loop->send(start);
  ASSERT_TRUE(wait_for(
      *loop, [](const LoopState& s) { return s.sample.command[0].u > 20.0; }, 5s));
  LoopCommand estop;
  estop.kind = LoopCommand::Kind::kEstop;
  loop->send(estop);
  ASSERT_TRUE(wait_for(
      *loop, [](const LoopState& s) { return s.sample.mode == control::Mode::kEstop; }, 2s));
  const LoopState vented = loop->state();
  for (double p : vented.sample.command[0].pressure_kpa) EXPECT_EQ(p, 0.0);
  EXPECT_EQ(vented.trial_id, -1);
  // A trial cannot start while e-stopped: one that reaches the loop then (the API checked the
  // mode just before the e-stop) ends at once, so its record is closed.
  start.trial_id = 2;
  ASSERT_TRUE(loop->send_and_wait(start, 2s));
  EXPECT_EQ(loop->state().trial_id, -1);
  LoopCommand reset;
  reset.kind = LoopCommand::Kind::kEstopReset;
  ASSERT_TRUE(loop->send_and_wait(reset, 2s));
  EXPECT_EQ(loop->state().sample.mode, control::Mode::kIdle);
  ASSERT_TRUE(loop->send_and_wait(reset, 2s));  // a reset when not stopped changes nothing
  std::vector<LoopEvent> events;
  for (LoopEvent e; loop->next_event(e);) events.push_back(e);
  loop->stop();
  const auto kind_of = [](const LoopEvent& e) { return e.kind; };
  std::vector<LoopEvent::Kind> kinds;
  std::transform(events.begin(), events.end(), std::back_inserter(kinds), kind_of);
  using K = LoopEvent::Kind;
  ASSERT_EQ(kinds, (std::vector<K>{K::kEstop, K::kTrialEnded, K::kTrialEnded, K::kEstopReset}));
  EXPECT_EQ(events[1].trial_id, 1);
  EXPECT_EQ(events[1].code, static_cast<int>(TrialOutcome::kEstop));
  EXPECT_GT(events[1].wall_s, 0.0);
  EXPECT_EQ(events[2].trial_id, 2);
  EXPECT_EQ(events[2].code, static_cast<int>(TrialOutcome::kEstop));
  EXPECT_EQ(events[2].wall_s, 0.0);
}

TEST(ControlLoop, RefusedSamplesAreCounted) {
  RecordingSink sink;
  sink.refuse = true;
  auto loop = make_loop("paper-sim", &sink, 10.0);
  loop->start();
  LoopCommand start;
  start.kind = LoopCommand::Kind::kTrialStart;
  start.trial_id = 3;
  loop->send(start);
  ASSERT_TRUE(wait_for(
      *loop, [](const LoopState& s) { return s.dropped_samples > 100; }, 3s));
  loop->stop();
}

TEST(ControlLoop, RunsNearItsRateAndCountsItsPeriods) {
  auto loop = make_loop("paper-sim", nullptr, 1.0);
  loop->start();
  std::this_thread::sleep_for(300ms);
  const LoopState s = loop->state();
  loop->stop();
  EXPECT_GT(s.ticks, 200);  // ~300 at 1 kHz; a loaded machine may skip some
  std::int64_t counted = 0;
  for (auto c : s.period_histogram) counted += c;
  EXPECT_EQ(counted, s.ticks);
}

// A reset while the fault lasts: the safety layer latches it again at once, and the loop must
// say so (mode fault) instead of showing idle with a latched fault that no later reset can clear.
TEST(ControlLoop, AResetDuringALastingFaultFaultsAgainAndAResetAfterItClears) {
  const control::Preset preset = *control::find_preset("fma-1");
  auto sim = std::make_unique<hardware::SimPlant>(preset.plant, hardware::Seconds(preset.control_period_s));
  auto failing = std::make_unique<FailingPlant>(std::move(sim));
  FailingPlant* plant = failing.get();
  ControlLoop loop(preset, std::move(failing), nullptr, nullptr, LoopOptions{5.0, true, std::nullopt});
  loop.start();
  plant->failing = true;
  ASSERT_TRUE(wait_for(
      loop, [](const LoopState& s) { return s.sample.mode == control::Mode::kFault; }, 2s));
  LoopCommand reset;
  reset.kind = LoopCommand::Kind::kEstopReset;
  ASSERT_TRUE(loop.send_and_wait(reset, 1s));
  EXPECT_TRUE(wait_for(
      loop,
      [](const LoopState& s) {
        return s.sample.mode == control::Mode::kFault && s.safety == hardware::SafetyState::kFault;
      },
      2s))
      << "mode " << control::to_string(loop.state().sample.mode);
  plant->failing = false;
  ASSERT_TRUE(loop.send_and_wait(reset, 1s));
  EXPECT_TRUE(wait_for(
      loop,
      [](const LoopState& s) {
        return s.sample.mode == control::Mode::kIdle && s.safety == hardware::SafetyState::kOk;
      },
      2s))
      << "mode " << control::to_string(loop.state().sample.mode);
  loop.stop();
}

// A flapping tracker fills the event ring with holds while nobody reads it, yet the e-stop's
// event still gets in: holds may not take the ring's last slots. Without that reservation the
// e-stop event is one of the dropped.
TEST(ControlLoop, FlappingHoldsLeaveRoomInTheEventRingForAnEstop) {
  const control::Preset preset = *control::find_preset("fma-1");
  auto sim = std::make_unique<hardware::SimPlant>(preset.plant, hardware::Seconds(preset.control_period_s));
  ControlLoop loop(preset, std::make_unique<FlappingPlant>(std::move(sim)), nullptr, nullptr,
                   LoopOptions{5.0, true, std::nullopt});
  loop.start();
  // nobody drains the ring: it fills with hold / hold-ended pairs, and the rest are dropped
  ASSERT_TRUE(wait_for(
      loop, [](const LoopState& s) { return s.events_dropped > 100; }, 5s))
      << "events dropped: " << loop.state().events_dropped;
  LoopCommand estop;
  estop.kind = LoopCommand::Kind::kEstop;
  ASSERT_TRUE(loop.send_and_wait(estop, 1s));
  loop.stop();
  int holds = 0;
  int estops = 0;
  LoopEvent e;
  while (loop.next_event(e)) {
    if (e.kind == LoopEvent::Kind::kHold || e.kind == LoopEvent::Kind::kHoldEnded) ++holds;
    if (e.kind == LoopEvent::Kind::kEstop) ++estops;
  }
  EXPECT_EQ(estops, 1) << "the e-stop's event was dropped behind " << holds << " holds";
  EXPECT_GT(holds, 100);
  EXPECT_LT(holds, 256) << "holds took every slot of the ring";
}

// After warm-up a tick allocates nothing, whatever it does: the simulated plant inside the
// SafePlant every loop has (with limits tight enough to clamp and slew-limit), a trial's samples
// to the sink, every kind of command (an estimator and RBFNN set switch, gains, targets, a force,
// trial start and stop, e-stop and reset) and a plant fault with its reset. The operator new of
// tests/allocation_counter.hpp counts every thread's allocations; this thread only waits.
TEST(ControlLoop, TicksDoNotAllocateAfterWarmUp) {
  for (const char* name : {"fma-1", "fma-2", "paper-sim"}) {
    const control::Preset preset = *control::find_preset(name);
    auto sim_owned = std::make_unique<hardware::SimPlant>(preset.plant, hardware::Seconds(preset.control_period_s));
    hardware::SimPlant* sim = sim_owned.get();
    auto failing = std::make_unique<FailingPlant>(std::move(sim_owned));
    FailingPlant* plant = failing.get();
    hardware::SafetyLimits limits = hardware::default_safety(preset);
    for (auto& fma : limits.p_max_kpa) fma.fill(0.5 * fma[0]);
    limits.slew_kpa_per_s = 500.0;
    RecordingSink sink;
    sink.trial_ids.reserve(1 << 20);
    sink.seqs.reserve(1 << 20);
    ControlLoop loop(preset, std::move(failing), sim, &sink, LoopOptions{5.0, true, limits});
    loop.start();
    const auto ticks_past = [&loop](std::int64_t n) {
      const std::int64_t until = loop.state().ticks + n;
      return wait_for(
          loop, [until](const LoopState& s) { return s.ticks >= until; }, 20s);
    };
    const control::Vec3 target = testing::model_tip(preset, 0.8, 0.3);
    LoopCommand point;
    point.kind = LoopCommand::Kind::kTarget;
    point.vec = target;
    point.joints = control::reach(preset, target).joints;
    point.has_joints = true;
    LoopCommand start;
    start.kind = LoopCommand::Kind::kTrialStart;
    start.trial_id = 1;
    start.estimator = control::EstimatorKind::kRbfnn;
    // Warm-up: every path once (the first trial, the first switch), then the counted window.
    for (int round = 0; round < 2; ++round) {
      const long before = softarm::testing::g_allocations.load();
      ASSERT_TRUE(loop.send_and_wait(point, 5s));
      ASSERT_TRUE(loop.send_and_wait(start, 5s));
      ASSERT_TRUE(ticks_past(300));
      LoopCommand estimator;
      estimator.kind = LoopCommand::Kind::kEstimator;
      estimator.estimator = control::EstimatorKind::kRbfnnResidual;
      estimator.rbfnn_set = round == 0 ? control::RbfnnSet::kPaper : control::RbfnnSet::kDefault;
      estimator.anti_windup = 1;
      estimator.shaping = 1;
      ASSERT_TRUE(loop.send_and_wait(estimator, 5s));
      LoopCommand gains;
      gains.kind = LoopCommand::Kind::kGains;
      gains.gains = preset.gains;
      gains.gains.kp *= 1.1;
      ASSERT_TRUE(loop.send_and_wait(gains, 5s));
      LoopCommand force;
      force.kind = LoopCommand::Kind::kForce;
      force.vec = control::Vec3(1e-3, 0.0, 0.0);
      force.duration_s = 0.05;
      ASSERT_TRUE(loop.send_and_wait(force, 5s));
      estimator.estimator = control::EstimatorKind::kRbfnnJoint;
      ASSERT_TRUE(loop.send_and_wait(estimator, 5s));
      ASSERT_TRUE(ticks_past(300));
      LoopCommand stop;
      stop.kind = LoopCommand::Kind::kTrialStop;
      ASSERT_TRUE(loop.send_and_wait(stop, 5s));
      LoopCommand estop;
      estop.kind = LoopCommand::Kind::kEstop;
      ASSERT_TRUE(loop.send_and_wait(estop, 5s));
      LoopCommand reset;
      reset.kind = LoopCommand::Kind::kEstopReset;
      ASSERT_TRUE(loop.send_and_wait(reset, 5s));
      plant->failing = true;
      ASSERT_TRUE(wait_for(
          loop, [](const LoopState& s) { return s.sample.mode == control::Mode::kFault; }, 5s));
      plant->failing = false;
      ASSERT_TRUE(loop.send_and_wait(reset, 5s));
      estimator.estimator = control::EstimatorKind::kIntegral;
      estimator.rbfnn_set.reset();
      ASSERT_TRUE(loop.send_and_wait(estimator, 5s));
      ASSERT_TRUE(ticks_past(300));
      const long allocations = softarm::testing::g_allocations.load() - before;
      if (round == 1) {
        EXPECT_EQ(allocations, 0) << name;
      }
    }
    const LoopState s = loop.state();
    EXPECT_EQ(s.sample.mode, control::Mode::kIdle) << name;
    loop.stop();
    LoopEvent event;
    while (loop.next_event(event)) {
    }
  }
}

}  // namespace
}  // namespace softarm::server
