// The real-time control loop of `softarm serve`: its own thread, an absolute-deadline schedule,
// the measured period, missed cycles skipped and counted. Inside the loop: no allocation, no
// blocking lock, no I/O, no logging. Commands come in through a lock-free ring, the newest state
// goes out through a triple buffer, every sample of a trial goes to a SampleSink (the DB
// writer's ring) and loop events (trial ended, e-stop, fault) through another ring.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <thread>

#include "control/metrics.hpp"
#include "control/params.hpp"
#include "control/path.hpp"
#include "control/regulator.hpp"
#include "control/types.hpp"
#include "hardware/plant.hpp"
#include "hardware/safety.hpp"
#include "rt/handoff.hpp"

// Only pointed to here: its header brings MuJoCo, which the files that include this one (the
// App, the plan, the HTTP side) have no use for. control_loop.cpp includes it.
namespace softarm::hardware {
class SimPlant;
}  // namespace softarm::hardware

namespace softarm::server {

// Where the loop hands every sample of a running trial. push() is real-time safe: it never
// blocks and returns false (counted as dropped) when full.
class SampleSink {
 public:
  virtual ~SampleSink() = default;
  virtual bool push(std::int64_t trial_id, const control::Sample& sample) noexcept = 0;
  // The trial's last sample has been pushed.
  virtual void trial_ended(std::int64_t /*trial_id*/) noexcept {}
};

// A trial plan's commands the loop keeps, at most (preallocated; server/plan.hpp compiles a plan
// to them: one per action of a step).
inline constexpr std::size_t kMaxPlanCommands = 1024;

struct LoopCommand {
  enum class Kind : std::uint8_t { kTarget, kEstimator, kGains, kEstop, kEstopReset, kForce, kTrialStart, kTrialStop };
  Kind kind = Kind::kTarget;
  control::Vec3 vec = control::Vec3::Zero();  // target (m) or force (N)
  control::JointVars joints{};                // the model's inverse kinematics of a target
  bool has_joints = false;
  // kTarget, kTrialStart: a moving target from this command on (path time 0 at the tick that
  // applies it), replacing any point target. Not owned: the sender keeps it alive until the loop
  // has applied a later command that replaces it (App keeps it; see send_and_wait). A kTarget
  // without a path, or a kTrialStart with a target (has_joints), ends the path; e-stop and fault
  // end it too (the target stays where the path was).
  const control::Path* path = nullptr;
  control::EstimatorKind estimator = control::EstimatorKind::kIntegral;
  std::optional<control::RbfnnSet> rbfnn_set;  // estimator: the preset's set to select; none: keep
  std::int8_t anti_windup = -1;                // estimator: -1 keep, 0 off, 1 on
  std::int8_t shaping = -1;                    // estimator: -1 keep, 0 off, 1 on (reference shaping)
  control::Gains gains{};
  double duration_s = 0.0;  // force or trial duration; 0 = unlimited
  std::int64_t trial_id = -1;
  bool reset = false;    // trial start: sim plant back to rest first
  std::uint8_t end = 1;  // trial stop: the TrialOutcome it ends with (kStopped)
  // A trial plan's command (server/plan.hpp): kept until trial `trial_id` starts, then applied
  // when the trial has run at_tick samples (before that tick's update). -1: apply now.
  std::int64_t at_tick = -1;
  std::int32_t plan_step = -1;  // the plan's step it belongs to
};

struct LoopEvent {
  // kPlanStep: a plan's step was applied (code: its index), at the tick of its t_s.
  enum class Kind : std::uint8_t { kTrialEnded, kEstop, kEstopReset, kFault, kHold, kHoldEnded, kPlanStep };
  Kind kind = Kind::kTrialEnded;
  std::int64_t trial_id = -1;
  double t_s = 0.0;
  int code = 0;         // trial end status or hardware::FaultCode
  double wall_s = 0.0;  // trial ended: the wall-clock time of its ticks
  // Trial ended: its metrics, accumulated tick by tick while it ran (so ending a trial of any
  // length costs no pass over its samples), over `sim_s` of plant time.
  control::RunMetrics metrics{};
  double sim_s = 0.0;
};

// Trial end statuses carried by LoopEvent::code. kFailed: the server ended it because it could
// not keep logging it (disk full or failing); LoopCommand::end of a kTrialStop.
enum class TrialOutcome : int { kCompleted = 0, kStopped = 1, kEstop = 2, kFault = 3, kFailed = 4 };

inline constexpr int kPeriodBuckets = 12;  // loop period histogram, see kPeriodBucketEdges_s
inline constexpr std::array<double, kPeriodBuckets - 1> kPeriodBucketEdges_s{
    0.0002, 0.0005, 0.0008, 0.0009, 0.00095, 0.001, 0.00105, 0.0011, 0.0012, 0.0015, 0.002};

struct LoopState {
  control::Sample sample{};
  std::int64_t trial_id = -1;
  std::int64_t trial_seq = 0;  // samples of the current trial so far
  std::int64_t ticks = 0;
  std::int64_t overruns = 0;           // missed cycles, skipped
  std::int64_t dropped_samples = 0;    // samples the sink refused (this trial)
  std::int64_t events_dropped = 0;     // events the (nearly) full event ring could not take
  std::uint64_t commands_applied = 0;  // commands taken from the ring since start
  double rate_hz = 0.0;                // from the measured period (wall clock)
  double period_s = 0.0;               // last measured period (wall clock)
  double frame_age_s = 0.0;
  double stamp_s = 0.0;  // steady clock when published (latency checks)
  bool force_active = false;
  const control::Path* path = nullptr;  // the path the target follows, if any (not owned)
  double path_t_s = 0.0;                // its time
  bool anti_windup = false;             // the regulator's anti-windup switch
  bool shaping = false;                 // the regulator's reference shaping switch
  bool realtime_priority = false;       // the loop thread runs SCHED_FIFO
  hardware::SafetyState safety = hardware::SafetyState::kOk;
  hardware::FaultCode fault = hardware::FaultCode::kNone;       // the latched fault, if any
  std::array<std::int64_t, kPeriodBuckets> period_histogram{};  // counts since start
  double period_sum_s = 0.0;                                    // the histogram's sum (sim time, like its buckets)
  // |measured - nominal| wall period since start: the loop's timing error
  double jitter_sum_s = 0.0;
  double jitter_square_sum_s2 = 0.0;
  double jitter_max_s = 0.0;
};

struct LoopOptions {
  double time_scale = 1.0;  // sim runs this many times faster than wall clock
  bool simulated = true;
  // Below the controller for every plant (SPEC §8); p_max_kpa defaults to the preset's range.
  std::optional<hardware::SafetyLimits> safety;
};

class ControlLoop {
 public:
  // plant: owned; sim_plant: the same object if it is the simulated plant (disturbances, reset).
  ControlLoop(const control::Preset& preset, std::unique_ptr<hardware::Plant> plant, hardware::SimPlant* sim_plant,
              SampleSink* sink, LoopOptions options);
  ~ControlLoop();
  ControlLoop(const ControlLoop&) = delete;
  ControlLoop& operator=(const ControlLoop&) = delete;

  void start();  // activates the plant, starts the thread
  void stop();   // joins the thread, deactivates the plant

  // Any thread; serialised by a mutex on this (non-real-time) side. False if the ring is full.
  bool send(const LoopCommand& command);
  // send(), then wait until the loop has applied the command: false if the ring was full or the
  // loop did not get to it within the timeout.
  bool send_and_wait(const LoopCommand& command, std::chrono::milliseconds timeout);
  // Any thread, lock-free and wait-free: the loop vents and stops the trial at its next tick, as
  // for a kEstop command, but through no ring or mutex, so nothing queued can hold it up.
  void request_estop() noexcept { estop_requests_.fetch_add(1, std::memory_order_release); }
  // Any thread: a copy of the newest state.
  LoopState state();
  // One consumer thread: loop events in order.
  bool next_event(LoopEvent& out) noexcept { return events_.pop(out); }

  const control::Preset& preset() const noexcept { return preset_; }

 private:
  void run() noexcept;
  void tick(double period_wall_s) noexcept;
  void apply(const LoopCommand& command) noexcept;
  // Mode and events from a change of the safety layer's state (SafePlant owns it) since `was`.
  void check_safety(hardware::SafetyState was) noexcept;
  void end_trial(TrialOutcome how) noexcept;
  // A plan's command: staged for its trial (which has not started yet), else dropped.
  void stage(const LoopCommand& command) noexcept;
  void apply_due_plan_commands() noexcept;
  // A path begins (new: at its time 0) or a trial begins while one runs: the trial's tracking
  // window starts.
  void start_tracking(bool new_path) noexcept;
  void end_path() noexcept;
  void push_event(const LoopEvent& event) noexcept;

  control::Preset preset_;
  std::unique_ptr<hardware::SafePlant> plant_;  // wraps the plant given to the constructor
  hardware::SimPlant* sim_ = nullptr;
  SampleSink* sink_ = nullptr;
  LoopOptions options_;
  std::unique_ptr<control::Regulator> regulator_;

  std::thread thread_;
  std::atomic<bool> running_{false};
  std::atomic<bool> realtime_{false};
  std::mutex send_mutex_;
  std::mutex read_mutex_;
  rt::SpscRing<LoopCommand, 256> commands_;
  std::uint64_t sent_ = 0;                        // commands pushed, under send_mutex_
  std::atomic<std::uint64_t> estop_requests_{0};  // request_estop() calls
  std::uint64_t estop_requests_seen_ = 0;         // loop thread: the count acted on
  static constexpr std::size_t kEventSlots = 256;
  // Hold events may not take the last of these: a flapping tracker cannot crowd out the trial
  // end, e-stop or fault events (a handful at most, each needs an operator or a trial).
  static constexpr std::size_t kReservedEventSlots = 32;
  rt::SpscRing<LoopEvent, kEventSlots> events_;
  rt::TripleBuffer<LoopState> state_;

  // loop-thread state
  control::Measurement measurement_{};
  control::Command command_{};
  control::Mode mode_ = control::Mode::kIdle;
  double t_s_ = 0.0;  // plant time
  std::int64_t trial_id_ = -1;
  std::int64_t trial_seq_ = 0;
  std::int64_t trial_ticks_ = 0;         // samples the trial lasts; 0 = until stopped
  double trial_wall_s_ = 0.0;            // wall-clock time of the trial's ticks
  double trial_sim_s_ = 0.0;             // plant time of the trial's ticks
  control::MetricsAccumulator metrics_;  // the running trial's
  // The running trial's tracking of a path (allocated here, fed per tick).
  std::unique_ptr<control::TrackingAccumulator> tracking_;
  double tracking_t_s_ = 0.0;  // time since tracking_->start()
  const control::Path* path_ = nullptr;
  double path_t_s_ = 0.0;
  // The plan of the staged or running trial: commands by tick, kMaxPlanCommands preallocated.
  std::unique_ptr<LoopCommand[]> plan_;
  std::size_t plan_size_ = 0;
  std::size_t plan_next_ = 0;            // the next one due
  std::int64_t plan_trial_ = -1;         // the trial the plan belongs to
  bool plan_running_ = false;            // its trial has started
  std::int32_t plan_step_applied_ = -1;  // the last step reported (kPlanStep)
  std::int64_t force_end_tick_ = 0;      // > 0: the tick the force ends at
  bool force_active_ = false;
  std::int64_t ticks_ = 0;
  std::int64_t overruns_ = 0;
  std::int64_t dropped_ = 0;
  std::int64_t events_dropped_ = 0;
  std::uint64_t commands_applied_ = 0;
  std::array<std::int64_t, kPeriodBuckets> histogram_{};
  double period_sum_s_ = 0.0;
  double jitter_sum_s_ = 0.0;
  double jitter_square_sum_s2_ = 0.0;
  double jitter_max_s_ = 0.0;
};

}  // namespace softarm::server
