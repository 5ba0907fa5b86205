// The whole controller of one manipulator for one tick: bending from the measured tip poses,
// filtered theta', the estimators of the target joint variables (integral observers (12) or
// RBFNNs, one per regulated coordinate as Corollary 1, alone or as the feedforward of a residual
// integral action, or one multivariable RBFNN), the control law (24) per FMA, and the
// allocation to chamber pressures. Everything is allocated at construction; update() and the
// setters marked so are real-time safe.
#pragma once

#include <array>
#include <optional>
#include <utility>

#include "control/controller.hpp"
#include "control/kinematics.hpp"
#include "control/params.hpp"
#include "control/rbfnn.hpp"
#include "control/shaping.hpp"
#include "control/types.hpp"

namespace softarm::control {

class Regulator {
 public:
  // Not real-time; throws std::invalid_argument for inconsistent presets.
  explicit Regulator(const Preset& preset);

  // Real-time safe setters.
  void set_gains(const Gains& gains) noexcept;
  // model_joints: the model's inverse kinematics of the target (control/workspace.hpp). The
  // Jacobian variant starts its estimates there; the paper's estimators ignore it.
  void set_target(const Vec3& target_m, const JointVars* model_joints = nullptr) noexcept;
  // Bumpless: the new estimator starts from the current estimates. With `set`, the preset's
  // RBFNN set `set` too (as select_rbfnn_set), in the same hand-over: the networks and residuals
  // forget and the observers restart from the current estimates once (learning_restarts()).
  // The same estimator and no set: nothing changes.
  void set_estimator(EstimatorKind kind, std::optional<RbfnnSet> set = std::nullopt) noexcept;
  void set_mapping(MappingKind kind) noexcept { mapping_ = kind; }
  // Preset::anti_windup at run time. Turned on, an observer beyond its limits is clamped into
  // them, and the estimate follows at the next update.
  void set_anti_windup(bool on) noexcept;
  // Preset::shaping at run time. Turned on, the reference starts at rest on the target; turned
  // off, it jumps to the target. Shaped, the Jacobian variant takes no model feed-forward
  // (model_joints of set_target): its integral action follows the reference, as a path.
  void set_shaping(bool on) noexcept;

  // Clears the RBFNN data (the integral observer acts until the next first fit, so the change
  // never jumps). Throws std::invalid_argument for invalid parameters: not real-time.
  void set_rbfnn(const RbfnnParams& params);
  // Real-time safe (no allocation, no throw): the preset's RBFNN set `set` from the table the
  // constructor built and checked; the same effect as set_rbfnn() with that set.
  void select_rbfnn_set(RbfnnSet set) noexcept { set_estimator(estimator_, set); }

  // Start from the measured state: estimates = measured joint variables, delta_hat = 0; the
  // shaped reference at rest at the measured tip.
  void reset(const Measurement& m) noexcept;

  // One tick: reads m, writes the command. m.period_s is the measured period. With m.hold
  // (stale tracker, SPEC §8) every estimator and integrator is frozen and the last command repeats.
  void update(const Measurement& m, Command& out) noexcept;

  // Real-time: only the measured bending (theta, phi, theta') from m, nothing integrated or
  // commanded: what the estimates show while the arm is vented (e-stop, fault).
  void observe(const Measurement& m) noexcept { update_bending(m); }

  const std::array<FmaEstimate, kMaxFmas>& estimates() const noexcept { return estimate_; }
  const Command& last_command() const noexcept { return command_; }
  const Vec3& target() const noexcept { return target_m_; }
  // What the estimators regulate to: the shaped reference, or the target with shaping off.
  const Vec3& reference() const noexcept { return shaping_ ? shaper_.reference_m() : target_m_; }
  bool shaping() const noexcept { return shaping_; }
  const Gains& gains() const noexcept { return gains_; }
  EstimatorKind estimator() const noexcept { return estimator_; }
  MappingKind mapping() const noexcept { return mapping_; }
  bool anti_windup() const noexcept { return anti_windup_; }
  const RbfnnParams& rbfnn_params() const noexcept { return rbfnn_params_; }
  const Preset& preset() const noexcept { return preset_; }
  // True once every RBFNN channel (rbfnn-joint: its network) has had its first fit (before it,
  // the integral observer acts).
  bool rbfnn_fitted() const noexcept;
  const JointRbfnn& joint_rbfnn() const noexcept { return joint_; }
  // How often the networks and observers have restarted (an estimator or set change, reset()):
  // one per change, however many things changed together.
  long learning_restarts() const noexcept { return learning_restarts_; }

 private:
  double& variable(const ObserverChannel& c) noexcept;  // the estimate a channel drives
  int saturation_for(const ObserverChannel& c) const noexcept;
  bool phi_frozen(const ObserverChannel& c) const noexcept;
  bool plane_regulated(int fma) const noexcept;  // a channel regulates FMA fma's bending plane
  void update_bending(const Measurement& m) noexcept;
  // The rate of (12) per channel: per coordinate (decoupled) or through the model Jacobian.
  void integral_rates(const Vec3& error_m, std::array<double, kMaxChannels>& rate) const noexcept;
  void update_integral(const Vec3& error_m, double period_s) noexcept;
  // rbfnn-residual and rbfnn-joint: theta_hat = feedforward + residual integral (12).
  void update_residual(const Measurement& m, const Vec3& tip_m, const Vec3& error_m, double period_s) noexcept;
  // Every network configured for params (checked before): real-time.
  void apply_rbfnn(const RbfnnParams& params) noexcept;
  // The networks and residuals forget, the observers restart from the current estimates.
  void restart_learning() noexcept;
  void configure_joint(const RbfnnParams& params) noexcept;
  void fit_joint_prior(const RbfnnParams& params);  // not real-time
  // The learned feedforward at `target`: per channel whether the network may be used there and
  // what it predicts. Real-time (the joint network's 64 Gaussians: call it once per target).
  void learned_feedforward(const Vec3& target, std::array<double, kMaxChannels>& feedforward,
                           std::array<bool, kMaxChannels>& usable) const noexcept;
  void clear_learning() noexcept;
  // Channels whose network has become usable start their residual (see regulator.cpp).
  void hand_over(const std::array<double, kMaxChannels>& feedforward,
                 const std::array<bool, kMaxChannels>&
                     usable) noexcept;  // every network and residual forgets (bumpless hand-over)
  void update_rbfnn(const Measurement& m, const Vec3& tip_m, const Vec3& error_m, double period_s) noexcept;

  Preset preset_;
  ChainModel chain_;
  Gains gains_;
  RbfnnParams rbfnn_params_;
  // The preset's sets by RbfnnSet, checked at construction: what select_rbfnn_set() applies.
  std::array<RbfnnParams, kRbfnnSets> rbfnn_sets_{};
  long learning_restarts_ = 0;
  std::array<std::pair<double, double>, kMaxChannels> rbfnn_input_range_{};  // per channel
  double length_scale_m_ = 1.0;  // total model length: errors of (12) are normalised by it
  EstimatorKind estimator_ = EstimatorKind::kIntegral;
  MappingKind mapping_ = MappingKind::kDecoupled;
  bool anti_windup_ = true;
  Vec3 target_m_ = Vec3::Zero();
  bool shaping_ = false;
  ReferenceShaper shaper_;
  bool learnt_ = false;  // an update ran since reset(): the estimates hold more than the model

  std::array<IdaPbc, kMaxFmas> law_{};
  std::array<IntegralObserver, kMaxChannels> observer_{};
  std::array<Rbfnn, kMaxChannels> rbfnn_{};
  // Residual integral action of rbfnn-residual / rbfnn-joint: r' = (12)'s rate, theta_hat =
  // feedforward + r; its limits follow the feedforward so that the clamp acts on theta_hat.
  std::array<IntegralObserver, kMaxChannels> residual_{};
  std::array<bool, kMaxChannels> residual_active_{};    // the channel's feedforward is in use
  std::array<double, kMaxChannels> handover_offset_{};  // decays to 0 after a hand-over
  Vec3 tip_m_ = Vec3::Zero();                           // last measured tip (hand-over at a target change)
  JointRbfnn joint_;        // rbfnn-joint's network (with a model prior: the correction to it)
  JointRbfnn joint_prior_;  // fit of the model's inverse kinematics, at construction
  bool joint_has_prior_ = false;
  JointRbfnn::Input joint_lo_ = JointRbfnn::Input::Zero();  // reachable range of each input
  JointRbfnn::Input joint_hi_ = JointRbfnn::Input::Zero();
  // The joint network's prediction at the reference, recomputed only when the reference or the
  // fit changes (64 Gaussians cost more than a tick's budget): at rest on a point target, not
  // while a shaped reference or a path moves.
  std::array<double, kMaxChannels> joint_prediction_{};
  std::array<bool, kMaxChannels> joint_usable_{};
  long joint_prediction_fit_ = -1;
  Vec3 joint_prediction_at_m_ = Vec3::Zero();  // the reference it was computed at
  bool joint_prediction_valid_ = false;
  std::array<FmaEstimate, kMaxFmas> estimate_{};
  Command command_{};

  // theta' by a filtered difference of tracker frames
  std::array<double, kMaxFmas> theta_prev_rad_{};
  double frame_time_prev_s_ = 0.0;
  bool have_prev_frame_ = false;
  // theta of each FMA projected on its commanded bending plane (what (15) acts on)
  std::array<double, kMaxFmas> theta_plane_rad_{};
  std::array<double, kMaxFmas> theta_plane_dot_{};
};

// One tick's logged sample (SPEC §6 columns), for the server's loop and a headless run alike:
// seq, t_s and mode are the caller's; the estimator, estimates, target and FMAs come from the
// regulator, the tips from the measurement, the command is the controller's (before the safety
// layer). Real-time.
void fill_sample(Sample& out, std::int64_t seq, double t_s, Mode mode, const Regulator& regulator, const Measurement& m,
                 const Command& command) noexcept;
// The effort term of the run metrics: sum over the FMAs of u^2.
double sample_effort(const Sample& s) noexcept;

}  // namespace softarm::control
