// The simulated plant (SPEC §3): the MuJoCo chain of hardware/mjcf.hpp, driven by a bending
// moment proportional to u in the plane phi as the rigid-link model (2), behind a model of the
// pressure regulators and of the tracker.
//
// Actuation: FMA j's chamber pressures (through the regulator model, if enabled) give (u, phi)
// by eq. (1); the moment M = moment_per_u_nm * u acts on every joint of FMA j about
// a(phi) = sin(phi) x - cos(phi) z of the joint's frame, i.e. M sin(phi) on the +x hinge and
// M cos(phi) on the -z hinge (planar: M on the single hinge). Without regulators (paper-sim)
// the command's u and phi_rad are applied directly as an ideal input.
//
// Regulators, per chamber: the command, clamped to [0, p_max], passes a slew limiter and then a
// first-order lag (exact discretisation per MuJoCo step).
//
// Tracker: ideal (every read fresh, exact, no latency) or frames captured every 1/rate_hz of sim
// time and delivered latency_s later, each with Gaussian position noise per axis and a random
// rotation (rotation vector with angle_noise_rad per axis) applied in the base frame. The arm is
// at rest before t = 0, so the frames a streaming tracker would have captured then are in the
// ring after reset(): a read at t = 0 already has a measurement.
//
// Integration: MuJoCo's Euler treats damping implicitly and stiffness explicitly. The fma
// chains' short, thick links make their highest modes heavily overdamped, so the implicit damping
// keeps them stable far beyond the presets' 0.2 ms (several ms under random inputs); accuracy,
// not stability, sets the step (SimPlantStability.StepSizeReport prints both). At large
// free-swing amplitudes Euler also dissipates energy numerically (SimPlantPhysics tests).
//
// 3-D bends: two hinges in series are not a rotation about a(phi). Along a hinge axis (phi = 0,
// +-pi/2) the statics are exact; in between each joint adds a small twist, so the tip's theta and
// phi differ slightly from M L / EI and the commanded phi (fma-1, theta = 0.73 rad, phi = 0.7:
// -0.06 % and -0.011 rad), part of the model uncertainty the controller sees.
//
// A divergence (MuJoCo's bad qpos/qvel/qacc warning, after which MuJoCo resets its state by
// itself) is latched: read() and write() return kFault until reset().
#pragma once

#include <mujoco/mujoco.h>

#include <array>
#include <cstdint>
#include <cstdio>
#include <random>
#include <vector>

#include "control/params.hpp"
#include "control/pressure.hpp"
#include "control/types.hpp"
#include "hardware/mjcf.hpp"
#include "hardware/plant.hpp"

namespace softarm::hardware {

// MuJoCo's warnings go through one process-wide hook (mju_user_warning), which the first SimPlant
// sets. It runs inside mj_step, on the control loop's thread in `softarm serve`, so it prints
// nothing: it counts the warning and keeps its message (the newest, at most
// kMujocoWarningChars - 1 characters), lock-free and allocation-free.
inline constexpr std::size_t kMujocoWarningChars = 160;
// Any thread: the warnings recorded since the process started.
std::uint64_t mujoco_warnings() noexcept;
// Not real-time (prints): one line "mujoco: ..." on `out` for the warnings recorded since the
// last report, if any; returns how many it covered. A caller that may print calls it: serve's
// event thread, simulate and sweep after their runs.
std::uint64_t report_mujoco_warnings(std::FILE* out);

class SimPlant final : public Plant {
 public:
  // Tracker frames kept: latency_s * rate_hz + 2 must fit (frames in flight and the one read).
  static constexpr int kFrameRing = 16;

  // Not real-time: builds the model and allocates everything the plant will use. Throws
  // std::invalid_argument if the control period is not a positive multiple of timestep_s, or the
  // tracker's rate/latency do not fit the frame ring; std::runtime_error if MuJoCo rejects the
  // model.
  SimPlant(const control::PlantParams& params, Seconds control_period);
  ~SimPlant() override = default;

  // Not real-time. Back to rest (reset()).
  void activate() override;
  void deactivate() noexcept override {}

  // Real-time: the newest measurement at the plant's sim time (`now` is not used: the sim keeps
  // its own clock). kFault after a divergence; kStale if no tracker frame exists.
  PlantStatus read(Seconds now, Seconds period, control::Measurement& out) noexcept override;
  // Real-time: applies the command and advances the physics by round(period / timestep_s) >= 1
  // MuJoCo steps (the constructor's control period if `period` is not positive and finite; at
  // most 1 s of sim time).
  // A non-finite command returns kFault: a non-finite chamber pressure vents that chamber, a
  // non-finite ideal (u, phi) acts as zero input.
  PlantStatus write(Seconds now, Seconds period, const control::Command& cmd) noexcept override;

  std::string name() const override { return "sim"; }

  // Real-time: back to rest: qpos = qvel = 0, pressures 0, time 0, no tip force, tracker ring
  // holding only the rest frames, noise generator re-seeded (a reset run repeats itself exactly).
  void reset() noexcept;
  // Real-time: constant force (base frame, N) on the last FMA's tip point until changed;
  // zero removes it.
  void set_tip_force(const control::Vec3& force_n) noexcept;

  double time_s() const noexcept { return data_->time; }
  // Noise-free tip position of the last FMA (base frame).
  control::Vec3 true_tip() const noexcept;
  // Noise-free tip pose of FMA `fma` (0-based).
  control::Pose true_pose(int fma) const noexcept;
  // Actual chamber pressures of FMA `fma` (0-based); zeros without regulators.
  const std::array<double, control::kChambers>& pressure_kpa(int fma) const noexcept {
    return pressure_kpa_[static_cast<std::size_t>(fma)];
  }
  // The (u, phi) acting on FMA `fma` (0-based) in the last step.
  control::PolarInput applied_input(int fma) const noexcept { return applied_[static_cast<std::size_t>(fma)]; }
  // MuJoCo steps one write() makes for this period.
  int substeps(Seconds period) const noexcept;

  const control::PlantParams& params() const noexcept { return params_; }
  const mjModel* model() const noexcept { return model_.get(); }
  // For tests: state and kinematics. After writing qpos or qvel, call mj_forward before read()
  // or write() (write() relies on the kinematics of the current state being computed).
  mjData* data() noexcept { return data_.get(); }
  int nq() const noexcept { return model_->nq; }

 private:
  struct Frame {
    std::int64_t seq = 0;                                // frame number k, captured at k / rate_hz
    double capture_s = 0.0;                              // sim time of the capture
    std::array<control::Pose, control::kMaxFmas> tip{};  // [kMaxFmas] measured, noise included
  };

  void step_regulators(const control::Command& cmd) noexcept;
  void apply_forces() noexcept;
  void capture_frame(std::int64_t seq, double capture_s) noexcept;
  bool diverged() const noexcept;

  control::PlantParams params_;
  double control_period_s_ = 0.0;
  ModelPtr model_;
  DataPtr data_;

  // Model lookups.
  std::array<int, control::kMaxFmas> tip_site_{};     // [kMaxFmas] site id of each FMA's tip
  int force_body_ = -1;                               // last FMA's last link
  std::vector<std::array<int, 2>> dof_;               // [fmas*links][x dof or -1, z dof]
  std::array<int, control::kMaxFmas> first_joint_{};  // [kMaxFmas] dof_ row of FMA j's link 1

  // Regulators: [kMaxFmas][kChambers] actual pressures and slew-limited set points.
  std::array<std::array<double, control::kChambers>, control::kMaxFmas> pressure_kpa_{};
  std::array<std::array<double, control::kChambers>, control::kMaxFmas> reference_kpa_{};
  double lag_gain_ = 1.0;                                         // 1 - exp(-timestep / time_constant)
  double slew_step_kpa_ = 0.0;                                    // slew_kpa_per_s * timestep
  std::array<control::PolarInput, control::kMaxFmas> applied_{};  // [kMaxFmas] (u, phi) acting

  control::Vec3 tip_force_n_ = control::Vec3::Zero();

  // Tracker.
  std::array<Frame, kFrameRing> ring_{};  // [kFrameRing] circular, oldest overwritten
  int ring_size_ = 0;                     // frames held (newest at ring_head_ - 1)
  int ring_head_ = 0;
  std::int64_t next_seq_ = 0;  // next frame to capture
  // Newest frame read() has returned; reset() sets the lowest int64 (rest frames before t = 0
  // have negative numbers).
  std::int64_t last_read_seq_ = 0;
  std::mt19937 rng_;
  std::normal_distribution<double> normal_{0.0, 1.0};

  bool faulted_ = false;
};

}  // namespace softarm::hardware
