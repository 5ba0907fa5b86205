#include "server/control_loop.hpp"

#include <pthread.h>
#include <sched.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "control/workspace.hpp"
#include "hardware/sim_plant.hpp"

namespace softarm::server {
namespace {

using Clock = std::chrono::steady_clock;

int bucket_of(double period_s) noexcept {
  int b = 0;
  while (b < kPeriodBuckets - 1 && period_s > kPeriodBucketEdges_s[b]) ++b;
  return b;
}

}  // namespace

ControlLoop::ControlLoop(const control::Preset& preset, std::unique_ptr<hardware::Plant> plant,
                         hardware::SimPlant* sim_plant, SampleSink* sink, LoopOptions options)
    : preset_(preset), sim_(sim_plant), sink_(sink), options_(options), metrics_(control::regulated_axes(preset)) {
  if (!plant) throw std::invalid_argument("control loop: no plant");
  plant_ = std::make_unique<hardware::SafePlant>(std::move(plant),
                                                 options_.safety.value_or(hardware::default_safety(preset_)));
  if (!(options_.time_scale > 0.0) || !std::isfinite(options_.time_scale))
    throw std::invalid_argument("control loop: time scale must be a positive number");
  regulator_ = std::make_unique<control::Regulator>(preset_);
  regulator_->set_target(control::rest_tip(preset_));
  plan_ = std::make_unique<LoopCommand[]>(kMaxPlanCommands);
  tracking_ = std::make_unique<control::TrackingAccumulator>();
}

ControlLoop::~ControlLoop() { stop(); }

void ControlLoop::start() {
  if (running_.exchange(true)) return;
  try {
    plant_->activate();
  } catch (...) {
    running_ = false;  // a later start() tries again
    throw;
  }
  // The regulator starts from a measurement: a real tracker needs a moment for its first frame.
  const auto first_frame_deadline = Clock::now() + std::chrono::seconds(3);
  // (Asked of the plant itself: the safety layer would call the wait a lost tracker.)
  const hardware::Seconds first_period(preset_.control_period_s);
  hardware::PlantStatus first = hardware::PlantStatus::kStale;
  while ((first = plant_->inner().read(hardware::Seconds(0.0), first_period, measurement_)) !=
         hardware::PlantStatus::kOk) {
    if (first == hardware::PlantStatus::kFault || Clock::now() > first_frame_deadline) {
      plant_->deactivate();
      running_ = false;
      throw std::runtime_error(first == hardware::PlantStatus::kFault
                                   ? "control loop: the plant failed at start (tracker driver failed)"
                                   : "control loop: no complete tracker frame within 3 s of start");
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  regulator_->reset(measurement_);
  regulator_->set_target(control::rest_tip(preset_));
  thread_ = std::thread([this] { run(); });
  // A real-time priority where the process may have one (root, CAP_SYS_NICE, rtprio limit);
  // otherwise the loop runs at normal priority and says so in its state.
  sched_param param{};
  param.sched_priority = 80;
  realtime_ = pthread_setschedparam(thread_.native_handle(), SCHED_FIFO, &param) == 0;
}

void ControlLoop::stop() {
  if (!running_.exchange(false)) return;
  if (thread_.joinable()) thread_.join();
  plant_->deactivate();
}

bool ControlLoop::send(const LoopCommand& command) {
  std::lock_guard lock(send_mutex_);
  if (!commands_.push(command)) return false;
  ++sent_;
  return true;
}

bool ControlLoop::send_and_wait(const LoopCommand& command, std::chrono::milliseconds timeout) {
  std::uint64_t mine = 0;
  {
    std::lock_guard lock(send_mutex_);
    if (!commands_.push(command)) return false;
    mine = ++sent_;
  }
  const auto end = Clock::now() + timeout;
  while (state().commands_applied < mine) {
    if (Clock::now() > end) return false;
    std::this_thread::sleep_for(std::chrono::microseconds(200));
  }
  return true;
}

LoopState ControlLoop::state() {
  std::lock_guard lock(read_mutex_);
  return state_.read();
}

void ControlLoop::run() noexcept {
  const auto period = std::chrono::duration_cast<Clock::duration>(
      std::chrono::duration<double>(preset_.control_period_s / options_.time_scale));
  auto deadline = Clock::now();
  auto last = deadline;
  while (running_.load(std::memory_order_relaxed)) {
    deadline += period;
    std::this_thread::sleep_until(deadline);
    const auto now = Clock::now();
    // Missed cycles are skipped, not made up: the plant gets one command per deadline kept.
    if (now - deadline >= period) {
      const auto missed = (now - deadline) / period;
      overruns_ += missed;
      deadline += missed * period;
    }
    const double period_wall_s = std::chrono::duration<double>(now - last).count();
    last = now;
    tick(period_wall_s);
  }
}

void ControlLoop::tick(double period_wall_s) noexcept {
  ++histogram_[bucket_of(period_wall_s * options_.time_scale)];
  period_sum_s_ += period_wall_s * options_.time_scale;
  if (ticks_ > 0) {
    const double jitter = std::abs(period_wall_s - preset_.control_period_s / options_.time_scale);
    jitter_sum_s_ += jitter;
    jitter_square_sum_s2_ += jitter * jitter;
    jitter_max_s_ = std::max(jitter_max_s_, jitter);
  }
  ++ticks_;
  LoopCommand command;
  while (commands_.pop(command)) {
    if (command.at_tick >= 0)
      stage(command);
    else
      apply(command);
    ++commands_applied_;
  }
  if (const std::uint64_t requests = estop_requests_.load(std::memory_order_acquire);
      requests != estop_requests_seen_) {
    estop_requests_seen_ = requests;
    LoopCommand estop;
    estop.kind = LoopCommand::Kind::kEstop;
    apply(estop);
  }

  // The simulated plant runs on its own clock, one control period per tick whatever the wall
  // clock did; hardware gets the measured period.
  const double period_s = options_.simulated ? preset_.control_period_s : period_wall_s;
  const hardware::Seconds now(t_s_);
  const hardware::Seconds period(period_s);

  apply_due_plan_commands();
  if (force_active_ && force_end_tick_ > 0 && ticks_ >= force_end_tick_ && sim_ != nullptr) {
    sim_->set_tip_force(control::Vec3::Zero());
    force_active_ = false;
  }
  if (path_ != nullptr) regulator_->set_target(path_->at(path_t_s_));
  // The safety layer owns the safety state; the loop acts on its changes over this tick (read's
  // stale or lost tracker, write's actuator or non-finite fault) in one check after the write.
  const hardware::SafetyState safety_before = plant_->state();
  plant_->read(now, period, measurement_);
  measurement_.period_s = period_s;
  // A fault latched by this read vents at once (SafePlant::write would vent anyway).
  if (mode_ == control::Mode::kEstop || mode_ == control::Mode::kFault ||
      plant_->state() == hardware::SafetyState::kFault) {
    command_ = control::Command{};  // vent: every chamber at 0
    command_.fmas = preset_.fmas;
    regulator_->observe(measurement_);  // the state keeps showing the measured bending
  } else {
    regulator_->update(measurement_, command_);
  }
  plant_->write(now, period, command_);
  check_safety(safety_before);

  LoopState& state = state_.back();
  control::Sample& s = state.sample;
  control::fill_sample(s, trial_id_ >= 0 ? trial_seq_ : ticks_, t_s_, mode_, *regulator_, measurement_, command_);
  if (trial_id_ >= 0) {
    if (sink_ != nullptr && !sink_->push(trial_id_, s)) ++dropped_;
    if (trial_seq_ == 0) metrics_.start(s.t_s, s.tip_m, s.target_m);
    metrics_.add(s.t_s, period_s, s.tip_m, s.target_m, control::sample_effort(s));
    if (tracking_->running()) {
      tracking_->add(tracking_t_s_, s.tip_m, s.target_m);
      tracking_t_s_ += period_s;
    }
    trial_sim_s_ += period_s;
    ++trial_seq_;
    trial_wall_s_ += period_wall_s;
    if (trial_ticks_ > 0 && trial_seq_ >= trial_ticks_) end_trial(TrialOutcome::kCompleted);
  }
  state.trial_id = trial_id_;
  state.trial_seq = trial_seq_;
  state.ticks = ticks_;
  state.overruns = overruns_;
  state.dropped_samples = dropped_;
  state.events_dropped = events_dropped_;
  state.commands_applied = commands_applied_;
  state.period_s = period_wall_s;
  state.rate_hz = period_wall_s > 0.0 ? 1.0 / period_wall_s : 0.0;
  state.frame_age_s = measurement_.frame_age_s;
  state.force_active = force_active_;
  state.path = path_;
  state.path_t_s = path_t_s_;
  state.anti_windup = regulator_->anti_windup();
  state.shaping = regulator_->shaping();
  state.realtime_priority = realtime_;
  state.safety = plant_->state();
  state.fault = plant_->fault();
  state.stamp_s = std::chrono::duration<double>(Clock::now().time_since_epoch()).count();
  state.period_histogram = histogram_;
  state.period_sum_s = period_sum_s_;
  state.jitter_sum_s = jitter_sum_s_;
  state.jitter_square_sum_s2 = jitter_square_sum_s2_;
  state.jitter_max_s = jitter_max_s_;
  state_.publish();
  t_s_ += period_s;
  if (path_ != nullptr) path_t_s_ += period_s;
}

void ControlLoop::start_tracking(bool new_path) noexcept {
  if (path_ == nullptr || trial_id_ < 0) return;
  // A path already running when the trial starts: its window opens one period into the trial
  // (waypoints: at once, or at the first waypoint if still ahead).
  const double start_s = new_path ? path_->tracking_start_s()
                         : path_->kind() == control::PathKind::kWaypoints
                             ? std::max(0.0, path_->tracking_start_s() - path_t_s_)
                             : path_->period_s();
  tracking_->start(control::regulated_axes(preset_), path_->moving_axes(), preset_.control_period_s, start_s,
                   path_->period_s());
  tracking_t_s_ = 0.0;
}

void ControlLoop::end_path() noexcept {
  path_ = nullptr;
  tracking_->stop();
}

void ControlLoop::check_safety(hardware::SafetyState was) noexcept {
  const hardware::SafetyState now = plant_->state();
  if (now == was) return;
  if (now == hardware::SafetyState::kFault) {
    if (mode_ != control::Mode::kFault) {
      mode_ = control::Mode::kFault;
      end_path();
      push_event(LoopEvent{LoopEvent::Kind::kFault, trial_id_, t_s_, static_cast<int>(plant_->fault())});
      if (trial_id_ >= 0) end_trial(TrialOutcome::kFault);
    }
  } else if (now == hardware::SafetyState::kHold) {
    push_event(LoopEvent{LoopEvent::Kind::kHold, trial_id_, t_s_, 0});
  } else if (was == hardware::SafetyState::kHold) {
    push_event(LoopEvent{LoopEvent::Kind::kHoldEnded, trial_id_, t_s_, 0});
  }
}

void ControlLoop::apply(const LoopCommand& c) noexcept {
  using Kind = LoopCommand::Kind;
  switch (c.kind) {
    case Kind::kTarget:
      if (c.path != nullptr) {
        if (mode_ == control::Mode::kEstop || mode_ == control::Mode::kFault) break;  // nothing moves
        path_ = c.path;
        path_t_s_ = 0.0;
        regulator_->set_target(path_->at(0.0));
        start_tracking(true);
        break;
      }
      end_path();
      regulator_->set_target(c.vec, c.has_joints ? &c.joints : nullptr);
      break;
    case Kind::kEstimator:
      // The estimator and the set in one hand-over: the observers restart once. Then the
      // switches, so that anti-windup turned on clamps the restarted observers (set_anti_windup).
      regulator_->set_estimator(c.estimator, c.rbfnn_set);
      if (c.anti_windup >= 0) regulator_->set_anti_windup(c.anti_windup == 1);
      if (c.shaping >= 0) regulator_->set_shaping(c.shaping == 1);
      break;
    case Kind::kGains: regulator_->set_gains(c.gains); break;
    case Kind::kEstop:
      if (mode_ != control::Mode::kEstop) {
        mode_ = control::Mode::kEstop;
        end_path();
        push_event(LoopEvent{LoopEvent::Kind::kEstop, trial_id_, t_s_, 0});
        if (trial_id_ >= 0) end_trial(TrialOutcome::kEstop);
      }
      break;
    case Kind::kEstopReset:
      if (mode_ == control::Mode::kEstop || mode_ == control::Mode::kFault) {
        // Start again from the measured state, holding the current target.
        if (sim_ != nullptr && mode_ == control::Mode::kFault) sim_->reset();
        // A fault that lasts latches again at the next read: check_safety sees that as a
        // change from the state the tick starts with (ok), not as the fault it already knew.
        plant_->reset_fault();
        mode_ = control::Mode::kIdle;
        const control::Vec3 target = regulator_->target();
        regulator_->reset(measurement_);
        regulator_->set_target(target);
        push_event(LoopEvent{LoopEvent::Kind::kEstopReset, -1, t_s_, 0});
      }
      break;
    case Kind::kForce:
      if (sim_ != nullptr) {
        sim_->set_tip_force(c.vec);
        force_active_ = c.vec.squaredNorm() > 0.0;
        // Counted in ticks, not summed plant time: a plan's force ends at the same sample as
        // in a headless run of the plan.
        force_end_tick_ = c.duration_s > 0.0 ? ticks_ + std::max<std::int64_t>(
                                                            1, std::llround(c.duration_s / preset_.control_period_s))
                                             : 0;
      }
      break;
    case Kind::kTrialStart:
      if (mode_ == control::Mode::kEstop || mode_ == control::Mode::kFault) {
        // Stopped after the API looked: the trial ends before its first sample, so its record
        // is closed like any other.
        const TrialOutcome how = mode_ == control::Mode::kEstop ? TrialOutcome::kEstop : TrialOutcome::kFault;
        push_event(LoopEvent{LoopEvent::Kind::kTrialEnded, c.trial_id, t_s_, static_cast<int>(how)});
        break;
      }
      if (trial_id_ >= 0) end_trial(TrialOutcome::kStopped);  // one trial at a time
      if (c.reset && sim_ != nullptr) {
        sim_->reset();
        force_active_ = false;
        t_s_ = 0.0;
        sim_->read(hardware::Seconds(0.0), hardware::Seconds(preset_.control_period_s), measurement_);
        regulator_->reset(measurement_);
      }
      regulator_->set_estimator(c.estimator);
      if (c.has_joints || c.path != nullptr) end_path();
      if (c.has_joints) regulator_->set_target(c.vec, &c.joints);
      if (c.path != nullptr) {
        path_ = c.path;
        path_t_s_ = 0.0;
        regulator_->set_target(path_->at(0.0));
      }
      trial_id_ = c.trial_id;
      trial_seq_ = 0;
      trial_wall_s_ = 0.0;
      trial_sim_s_ = 0.0;
      metrics_ = control::MetricsAccumulator(control::regulated_axes(preset_));
      tracking_->clear();
      start_tracking(c.path != nullptr);
      dropped_ = 0;
      // At least one tick: a duration shorter than half a period must not round to 0 (= until
      // stopped).
      trial_ticks_ =
          c.duration_s > 0.0 ? std::max<std::int64_t>(1, std::llround(c.duration_s / preset_.control_period_s)) : 0;
      mode_ = control::Mode::kRunning;
      // Its plan, if one was staged for it; a plan staged for another trial is dropped.
      if (plan_trial_ != c.trial_id) plan_size_ = 0;
      plan_next_ = 0;
      plan_running_ = plan_size_ > 0;
      plan_step_applied_ = -1;
      break;
    case Kind::kTrialStop:
      if (trial_id_ >= 0 && (c.trial_id < 0 || c.trial_id == trial_id_))
        end_trial(c.end == static_cast<std::uint8_t>(TrialOutcome::kFailed) ? TrialOutcome::kFailed
                                                                            : TrialOutcome::kStopped);
      break;
  }
}

void ControlLoop::stage(const LoopCommand& c) noexcept {
  if (plan_running_ && trial_id_ >= 0) return;  // the running trial's plan stays as it is
  if (plan_running_ || plan_trial_ != c.trial_id) {
    plan_running_ = false;
    plan_size_ = 0;
    plan_trial_ = c.trial_id;
  }
  if (plan_size_ < kMaxPlanCommands) plan_[plan_size_++] = c;
}

void ControlLoop::apply_due_plan_commands() noexcept {
  if (!plan_running_ || trial_id_ != plan_trial_) return;
  while (plan_next_ < plan_size_ && plan_[plan_next_].at_tick <= trial_seq_) {
    const LoopCommand& c = plan_[plan_next_++];
    apply(c);
    if (c.plan_step != plan_step_applied_) {
      plan_step_applied_ = c.plan_step;
      push_event(LoopEvent{LoopEvent::Kind::kPlanStep, trial_id_, t_s_, c.plan_step});
    }
  }
}

void ControlLoop::end_trial(TrialOutcome how) noexcept {
  if (sink_ != nullptr) sink_->trial_ended(trial_id_);
  plan_running_ = false;
  plan_size_ = 0;
  control::RunMetrics metrics = metrics_.result();
  metrics.tracking = tracking_->result();
  tracking_->clear();
  push_event(LoopEvent{LoopEvent::Kind::kTrialEnded, trial_id_, t_s_, static_cast<int>(how), trial_wall_s_, metrics,
                       trial_sim_s_});
  trial_id_ = -1;
  trial_ticks_ = 0;
  if (mode_ == control::Mode::kRunning) mode_ = control::Mode::kIdle;
}

void ControlLoop::push_event(const LoopEvent& event) noexcept {
  // Hold and hold-ended stop short of the last kReservedEventSlots slots (control_loop.hpp).
  const bool minor = event.kind == LoopEvent::Kind::kHold || event.kind == LoopEvent::Kind::kHoldEnded;
  if (!events_.push(event, minor ? kEventSlots - kReservedEventSlots : kEventSlots)) ++events_dropped_;
}

}  // namespace softarm::server
