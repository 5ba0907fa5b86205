#include "hardware/sim_plant.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <limits>
#include <mutex>
#include <stdexcept>
#include <string>

namespace softarm::hardware {
namespace {

// MuJoCo's warnings (a diverging simulation) arrive inside mj_step, on the control loop's thread
// in `softarm serve`: the hook records them and a thread that may print reports them
// (report_mujoco_warnings). Any thread can warn (a sweep runs plants on several): the count is
// atomic, and the newest message is copied by whichever warning holds writing_ (one that finds
// it taken is counted only). Nobody waits for it.
struct WarningRecord {
  std::atomic<std::uint64_t> count{0};
  std::atomic<std::uint64_t> reported{0};
  std::atomic_flag writing = ATOMIC_FLAG_INIT;
  std::array<char, kMujocoWarningChars> message{};
};
WarningRecord g_warnings;

void record_warning(const char* message) noexcept {
  g_warnings.count.fetch_add(1, std::memory_order_relaxed);
  if (g_warnings.writing.test_and_set(std::memory_order_acquire)) return;
  std::size_t n = 0;
  for (; n + 1 < g_warnings.message.size() && message != nullptr && message[n] != '\0'; ++n)
    g_warnings.message[n] = message[n];
  g_warnings.message[n] = '\0';
  g_warnings.writing.clear(std::memory_order_release);
}

// Sim time is a sum of steps: compare schedule times with a margin far below one step.
constexpr double kTimeEpsilon_s = 1e-9;
constexpr double kMaxWrite_s = 1.0;  // longest period one write() simulates

int find_id(const mjModel* model, mjtObj type, const std::string& name) {
  const int id = mj_name2id(model, type, name.c_str());
  if (id < 0) throw std::runtime_error("sim plant: model has no element " + name);
  return id;
}

// MuJoCo's xmat / site_xmat are row-major 3x3 with the frame's axes as columns.
control::Mat3 rotation_from(const mjtNum* xmat) noexcept {
  control::Mat3 r;
  for (int row = 0; row < 3; ++row) {
    for (int col = 0; col < 3; ++col) r(row, col) = xmat[3 * row + col];
  }
  return r;
}

bool finite(double value) noexcept { return std::isfinite(value); }

}  // namespace

std::uint64_t mujoco_warnings() noexcept { return g_warnings.count.load(std::memory_order_relaxed); }

std::uint64_t report_mujoco_warnings(std::FILE* out) {
  const std::uint64_t count = g_warnings.count.load(std::memory_order_relaxed);
  const std::uint64_t reported = g_warnings.reported.exchange(count, std::memory_order_relaxed);
  if (count <= reported) return 0;
  std::array<char, kMujocoWarningChars> message{};
  // A warning copying its message right now: report the count alone (the flag never waits).
  if (!g_warnings.writing.test_and_set(std::memory_order_acquire)) {
    message = g_warnings.message;
    g_warnings.writing.clear(std::memory_order_release);
  }
  const std::uint64_t n = count - reported;
  if (n == 1)
    std::fprintf(out, "mujoco: %s\n", message.data());
  else
    std::fprintf(out, "mujoco: %llu warnings, the last: %s\n", static_cast<unsigned long long>(n), message.data());
  std::fflush(out);
  return n;
}

SimPlant::SimPlant(const control::PlantParams& params, Seconds control_period)
    : params_(params), control_period_s_(control_period.count()), rng_(params.tracker.seed) {
  // Process-wide hook: set once, so plants built on several threads (a sweep) do not race on it.
  static std::once_flag warning_hook;
  std::call_once(warning_hook, [] { mju_user_warning = record_warning; });
  const double h = params_.timestep_s;
  if (!(control_period_s_ > 0.0) || !finite(control_period_s_)) {
    throw std::invalid_argument("sim plant: control period must be > 0");
  }
  if (!(h > 0.0) || !finite(h)) throw std::invalid_argument("sim plant: timestep_s must be > 0");
  const double ratio = control_period_s_ / h;
  if (ratio < 1.0 - 1e-9 || std::abs(ratio - std::round(ratio)) > 1e-6 * ratio) {
    throw std::invalid_argument("sim plant: the control period must be a multiple of timestep_s");
  }
  const control::TrackerModel& tracker = params_.tracker;
  if (!tracker.ideal) {
    if (!(tracker.rate_hz > 0.0) || !finite(tracker.rate_hz) || !(tracker.latency_s >= 0.0) ||
        !finite(tracker.latency_s) || !(tracker.position_noise_m >= 0.0) || !(tracker.angle_noise_rad >= 0.0)) {
      throw std::invalid_argument("sim plant: tracker rate must be > 0, latency and noise >= 0");
    }
    // Frames in flight plus the one being read.
    if (std::ceil(tracker.latency_s * tracker.rate_hz) + 2 > kFrameRing) {
      throw std::invalid_argument("sim plant: tracker latency_s * rate_hz exceeds the frame ring");
    }
  }
  const control::RegulatorModel& regulator = params_.regulator;
  if (regulator.enabled &&
      (!(regulator.p_max_kpa > 0.0) || !(regulator.slew_kpa_per_s > 0.0) || !(regulator.time_constant_s >= 0.0))) {
    throw std::invalid_argument("sim plant: regulator p_max and slew must be > 0, lag >= 0");
  }
  lag_gain_ = regulator.time_constant_s > 0.0 ? -std::expm1(-h / regulator.time_constant_s) : 1.0;
  slew_step_kpa_ = regulator.slew_kpa_per_s * h;

  model_ = make_model(params_);
  data_.reset(mj_makeData(model_.get()));
  if (!data_) throw std::runtime_error("sim plant: mj_makeData failed");

  for (int j = 0; j < params_.fmas; ++j) {
    tip_site_[j] = find_id(model_.get(), mjOBJ_SITE, tip_site_name(j + 1));
    first_joint_[j] = static_cast<int>(dof_.size());
    for (int i = 1; i <= params_.fma[j].links; ++i) {
      std::array<int, 2> dofs{-1, -1};
      if (!params_.planar) {
        dofs[0] = model_->jnt_dofadr[find_id(model_.get(), mjOBJ_JOINT, joint_name(j + 1, i, 'x'))];
      }
      dofs[1] = model_->jnt_dofadr[find_id(model_.get(), mjOBJ_JOINT, joint_name(j + 1, i, 'z'))];
      dof_.push_back(dofs);
    }
  }
  const int last = params_.fmas - 1;
  force_body_ = find_id(model_.get(), mjOBJ_BODY, link_body_name(last + 1, params_.fma[last].links));
  reset();
}

void SimPlant::activate() { reset(); }

void SimPlant::reset() noexcept {
  mjModel* m = model_.get();
  mjData* d = data_.get();
  mj_resetData(m, d);  // qpos = qpos0 (all hinges 0), qvel = 0, time = 0, applied forces 0
  mj_forward(m, d);
  for (auto& fma : pressure_kpa_) fma.fill(0.0);
  for (auto& fma : reference_kpa_) fma.fill(0.0);
  applied_.fill(control::PolarInput{});
  tip_force_n_.setZero();
  faulted_ = false;

  rng_.seed(params_.tracker.seed);
  normal_.reset();
  ring_size_ = 0;
  ring_head_ = 0;
  last_read_seq_ = std::numeric_limits<std::int64_t>::min();
  next_seq_ = 0;
  if (!params_.tracker.ideal) {
    // The arm rested before t = 0: the frames captured then that are delivered by now, or will
    // be, show the rest pose. The oldest of them is the newest one delivered by t = 0.
    const double rate = params_.tracker.rate_hz;
    const auto first = static_cast<std::int64_t>(std::floor(-params_.tracker.latency_s * rate));
    for (std::int64_t k = first; k < 0; ++k) capture_frame(k, static_cast<double>(k) / rate);
    capture_frame(0, 0.0);
    next_seq_ = 1;
  }
}

void SimPlant::set_tip_force(const control::Vec3& force_n) noexcept {
  tip_force_n_ = force_n.allFinite() ? force_n : control::Vec3::Zero();
}

int SimPlant::substeps(Seconds period) const noexcept {
  double period_s = period.count();
  if (!(period_s > 0.0) || !finite(period_s)) period_s = control_period_s_;
  const double steps = std::round(period_s / params_.timestep_s);
  // A stalled loop must not make one write() block for long: at most one second of sim time.
  const double max_steps = std::max(1.0, std::round(kMaxWrite_s / params_.timestep_s));
  return static_cast<int>(std::clamp(steps, 1.0, max_steps));
}

control::Vec3 SimPlant::true_tip() const noexcept {
  const mjtNum* p = data_->site_xpos + 3 * tip_site_[params_.fmas - 1];
  return {p[0], p[1], p[2]};
}

control::Pose SimPlant::true_pose(int fma) const noexcept {
  control::Pose pose;
  const int site = tip_site_[static_cast<std::size_t>(fma)];
  const mjtNum* p = data_->site_xpos + 3 * site;
  pose.position_m = {p[0], p[1], p[2]};
  pose.rotation = rotation_from(data_->site_xmat + 9 * site);
  return pose;
}

// Per chamber: clamp to [0, p_max], slew-limit the set point, first-order lag of the output.
void SimPlant::step_regulators(const control::Command& cmd) noexcept {
  const control::RegulatorModel& regulator = params_.regulator;
  for (int j = 0; j < params_.fmas; ++j) {
    for (int c = 0; c < control::kChambers; ++c) {
      double target = cmd.fma[j].pressure_kpa[c];
      if (!finite(target)) target = 0.0;  // vent on a nonsense command
      target = std::clamp(target, 0.0, regulator.p_max_kpa);
      double& reference = reference_kpa_[j][c];
      reference += std::clamp(target - reference, -slew_step_kpa_, slew_step_kpa_);
      double& pressure = pressure_kpa_[j][c];
      pressure = std::clamp(pressure + lag_gain_ * (reference - pressure), 0.0, regulator.p_max_kpa);
    }
    applied_[j] = control::input_from_pressures(pressure_kpa_[j]);
  }
}

// Needs the kinematics of the current state (mj_step1 or mj_forward done).
void SimPlant::apply_forces() noexcept {
  mjData* d = data_.get();
  for (int j = 0; j < params_.fmas; ++j) {
    const double moment = params_.fma[j].moment_per_u_nm * applied_[j].u;
    // About a(phi) = sin(phi) x - cos(phi) z: the +x hinge takes M sin(phi), the -z hinge
    // M cos(phi). Planar chains bend with signed u in the x-y plane only.
    const double about_x = params_.planar ? 0.0 : moment * std::sin(applied_[j].phi_rad);
    const double about_z = params_.planar ? moment : moment * std::cos(applied_[j].phi_rad);
    const int first = first_joint_[j];
    for (int i = 0; i < params_.fma[j].links; ++i) {
      const std::array<int, 2>& dofs = dof_[static_cast<std::size_t>(first + i)];
      if (dofs[0] >= 0) d->qfrc_applied[dofs[0]] = about_x;
      d->qfrc_applied[dofs[1]] = about_z;
    }
  }
  // The force acts at the tip point; xfrc_applied acts at the body's centre of mass, so add
  // the moment of the offset.
  const control::Vec3 tip = true_tip();
  const control::Vec3 com(d->xipos[3 * force_body_], d->xipos[3 * force_body_ + 1], d->xipos[3 * force_body_ + 2]);
  const control::Vec3 torque = (tip - com).cross(tip_force_n_);
  mjtNum* wrench = d->xfrc_applied + 6 * force_body_;
  for (int k = 0; k < 3; ++k) {
    wrench[k] = tip_force_n_[k];
    wrench[3 + k] = torque[k];
  }
}

void SimPlant::capture_frame(std::int64_t seq, double capture_s) noexcept {
  Frame& frame = ring_[static_cast<std::size_t>(ring_head_)];
  frame.seq = seq;
  frame.capture_s = capture_s;
  const control::TrackerModel& tracker = params_.tracker;
  for (int j = 0; j < params_.fmas; ++j) {
    const control::Pose truth = true_pose(j);
    control::Pose& measured = frame.tip[j];
    for (int k = 0; k < 3; ++k) {
      measured.position_m[k] = truth.position_m[k] + tracker.position_noise_m * normal_(rng_);
    }
    control::Vec3 error_rad;
    for (int k = 0; k < 3; ++k) error_rad[k] = tracker.angle_noise_rad * normal_(rng_);
    const double angle = error_rad.norm();
    const control::Mat3 error =
        angle > 0.0 ? Eigen::AngleAxisd(angle, error_rad / angle).toRotationMatrix() : control::Mat3::Identity();
    // Products of rotations drift from orthonormal by rounding: re-orthonormalise.
    measured.rotation = Eigen::Quaterniond(error * truth.rotation).normalized().toRotationMatrix();
  }
  ring_head_ = (ring_head_ + 1) % kFrameRing;
  ring_size_ = std::min(ring_size_ + 1, kFrameRing);
}

bool SimPlant::diverged() const noexcept {
  const mjData* d = data_.get();
  return d->warning[mjWARN_BADQPOS].number > 0 || d->warning[mjWARN_BADQVEL].number > 0 ||
         d->warning[mjWARN_BADQACC].number > 0;
}

PlantStatus SimPlant::write(Seconds /*now*/, Seconds period, const control::Command& cmd) noexcept {
  if (faulted_) return PlantStatus::kFault;
  mjModel* m = model_.get();
  mjData* d = data_.get();

  bool bad_command = false;
  const bool regulated = params_.regulator.enabled;
  if (!regulated) {
    for (int j = 0; j < params_.fmas; ++j) {
      const control::FmaCommand& fma = cmd.fma[j];
      if (finite(fma.u) && finite(fma.phi_rad)) {
        applied_[j] = control::PolarInput{fma.u, fma.phi_rad};
      } else {
        applied_[j] = control::PolarInput{};
        bad_command = true;
      }
    }
  } else {
    for (int j = 0; j < params_.fmas; ++j) {
      for (double p : cmd.fma[j].pressure_kpa) bad_command = bad_command || !finite(p);
    }
  }

  const double rate = params_.tracker.rate_hz;
  const int steps = substeps(period);
  for (int s = 0; s < steps; ++s) {
    const double time_before = d->time;
    // mj_step1 of the current state has run (reset(), the previous step): its kinematics place
    // the tip force, and read() sees the same state without another kinematics pass.
    if (regulated) step_regulators(cmd);
    apply_forces();
    mj_step2(m, d);
    mj_step1(m, d);
    // MuJoCo resets the state by itself when it diverges (time back to 0): latch the fault.
    if (diverged() || d->time < time_before) {
      faulted_ = true;
      mj_forward(m, d);
      return PlantStatus::kFault;
    }
    if (!params_.tracker.ideal && d->time + kTimeEpsilon_s >= static_cast<double>(next_seq_) / rate) {
      capture_frame(next_seq_, d->time);
      // A tracker faster than the step gets one frame per step.
      next_seq_ = std::max(next_seq_ + 1, static_cast<std::int64_t>(std::floor(d->time * rate + kTimeEpsilon_s)) + 1);
    }
  }
  return bad_command ? PlantStatus::kFault : PlantStatus::kOk;
}

PlantStatus SimPlant::read(Seconds /*now*/, Seconds period, control::Measurement& out) noexcept {
  const mjData* d = data_.get();
  out.t_s = d->time;
  out.period_s = period.count();
  out.fmas = params_.fmas;
  out.has_true_tip = true;
  out.true_tip_m = true_tip();
  for (int j = 0; j < control::kMaxFmas; ++j) {
    out.pressure_kpa[j] = j < params_.fmas ? pressure_kpa_[j] : std::array<double, control::kChambers>{};
  }
  if (faulted_) return PlantStatus::kFault;

  if (params_.tracker.ideal) {
    out.fresh = true;
    out.frame_age_s = 0.0;
    for (int j = 0; j < params_.fmas; ++j) out.tip[j] = true_pose(j);
    return PlantStatus::kOk;
  }

  // Newest frame delivered by now (captured at least latency_s ago).
  const double latest_capture = d->time - params_.tracker.latency_s + kTimeEpsilon_s;
  for (int n = 1; n <= ring_size_; ++n) {
    const Frame& frame = ring_[static_cast<std::size_t>((ring_head_ - n + kFrameRing) % kFrameRing)];
    if (frame.capture_s > latest_capture) continue;
    out.fresh = frame.seq != last_read_seq_;
    last_read_seq_ = frame.seq;
    out.frame_age_s = d->time - frame.capture_s;
    for (int j = 0; j < params_.fmas; ++j) out.tip[j] = frame.tip[j];
    return PlantStatus::kOk;
  }
  out.fresh = false;
  return PlantStatus::kStale;
}

}  // namespace softarm::hardware
