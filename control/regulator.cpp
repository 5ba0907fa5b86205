#include "control/regulator.hpp"

#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <numbers>
#include <stdexcept>

#include "control/metrics.hpp"
#include "control/pressure.hpp"
#include "control/workspace.hpp"

namespace softarm::control {
namespace {

bool is_theta(const ObserverChannel& c) { return c.variable == ObserverChannel::Variable::kTheta; }

}  // namespace

Regulator::Regulator(const Preset& preset)
    : preset_(preset), chain_(chain_model(preset)), gains_(preset.gains), rbfnn_params_(preset.rbfnn_default) {
  if (preset.fmas < 1 || preset.fmas > kMaxFmas) throw std::invalid_argument("preset: fmas must be 1 or 2");
  if (preset.channel_count < 1 || preset.channel_count > kMaxChannels)
    throw std::invalid_argument("preset: 1 to 3 observer channels");
  for (int c = 0; c < preset.channel_count; ++c) {
    const ObserverChannel& ch = preset.channels[c];
    if (ch.fma < 0 || ch.fma >= preset.fmas || ch.coordinate < 0 || ch.coordinate > 2)
      throw std::invalid_argument("preset: observer channel out of range");
  }
  length_scale_m_ = preset.observer_length_m > 0.0 ? preset.observer_length_m : preset.model.length_m * preset.fmas;
  mapping_ = preset.mapping;
  set_anti_windup(preset.anti_windup);
  for (int j = 0; j < preset.fmas; ++j) law_[j] = IdaPbc(preset.model, gains_);
  for (int c = 0; c < preset.channel_count; ++c) {
    const ObserverChannel& ch = preset.channels[c];
    if (is_theta(ch))
      observer_[c].set_limits(theta_range(preset, ch.fma).first, theta_range(preset, ch.fma).second);
    else
      observer_[c].set_limits(preset.limits.phi_min_rad, preset.limits.phi_max_rad);
  }
  rbfnn_input_range_ = coordinate_ranges(preset);
  for (int c = 0; c < preset.channel_count; ++c) {
    joint_lo_[c] = rbfnn_input_range_[c].first;
    joint_hi_[c] = rbfnn_input_range_[c].second;
  }
  // The prior is fitted once, here: selecting a set at run time must stay real-time.
  if (preset.rbfnn_default.model_prior)
    fit_joint_prior(preset.rbfnn_default);
  else if (preset.rbfnn_paper.model_prior)
    fit_joint_prior(preset.rbfnn_paper);
  // Both preset sets are checked here, so select_rbfnn_set() cannot fail later.
  for (const RbfnnSet set : {RbfnnSet::kPaper, RbfnnSet::kDefault}) {
    rbfnn_sets_[static_cast<std::size_t>(set)] = control::rbfnn_params(preset, set);
    set_rbfnn(control::rbfnn_params(preset, set));
  }
  command_.fmas = preset.fmas;
  target_m_ = rest_tip(preset);
  tip_m_ = target_m_;
  shaper_.set_limits(preset.shaping_limits);
  shaper_.set_shaped_axes(regulated_axes(preset));
  shaper_.reset(target_m_);
  shaping_ = preset.shaping;
}

void Regulator::set_gains(const Gains& gains) noexcept {
  gains_ = gains;
  for (int j = 0; j < preset_.fmas; ++j) law_[j].set_gains(gains);
}

void Regulator::set_anti_windup(bool on) noexcept {
  anti_windup_ = on;
  for (IntegralObserver& observer : observer_) observer.set_anti_windup(on);
  for (IntegralObserver& residual : residual_) residual.set_anti_windup(on);
}

void Regulator::configure_joint(const RbfnnParams& params) noexcept {
  joint_has_prior_ = params.model_prior && joint_prior_.fitted();
  RbfnnParams correction = params;
  // Without a bias and a linear term the correction decays to 0 away from its data: there the
  // prior alone speaks.
  if (joint_has_prior_) correction.affine = false;
  joint_.apply(correction, preset_.channel_count, preset_.channel_count, joint_lo_, joint_hi_);
  joint_prediction_valid_ = false;
}

void Regulator::fit_joint_prior(const RbfnnParams& params) {
  // The model's inverse kinematics as pairs (regulated coordinates, channel variables) on a grid
  // over the joint box: 200, 48^2 or 16^3 points for 1, 2 or 3 channels.
  const int count = preset_.channel_count;
  const int per = count == 1 ? 200 : (count == 2 ? 48 : 16);
  int total = 1;
  for (int c = 0; c < count; ++c) total *= per;
  RbfnnParams prior = params;
  prior.affine = true;
  prior.window = total;
  prior.first_batch = total;
  prior.batch = total;
  joint_prior_.configure(prior, count, count, joint_lo_, joint_hi_);
  for (int i = 0; i < total; ++i) {
    JointVars q;
    for (int j = 0; j < preset_.fmas; ++j) q.phi_rad[j] = preset_.fixed_phi_rad[j];
    JointRbfnn::Input in = JointRbfnn::Input::Zero();
    JointRbfnn::Output out = JointRbfnn::Output::Zero();
    int rest = i;
    for (int c = 0; c < count; ++c) {
      const ObserverChannel& ch = preset_.channels[c];
      const double s = static_cast<double>(rest % per) / (per - 1);
      rest /= per;
      const auto [lo, hi] = is_theta(ch)
                                ? theta_range(preset_, ch.fma)
                                : std::pair<double, double>{preset_.limits.phi_min_rad, preset_.limits.phi_max_rad};
      out[c] = lo + s * (hi - lo);
      (is_theta(ch) ? q.theta_rad[ch.fma] : q.phi_rad[ch.fma]) = out[c];
    }
    const Vec3 tip = tip_position(chain_, q);
    for (int c = 0; c < count; ++c) in[c] = tip[preset_.channels[c].coordinate];
    joint_prior_.add(in, out);
  }
  if (!joint_prior_.fitted()) throw std::invalid_argument("rbfnn-joint: the model prior cannot be fitted");
}

void Regulator::clear_learning() noexcept {
  for (int c = 0; c < preset_.channel_count; ++c) {
    rbfnn_[c].clear();
    residual_[c].reset(0.0);
    residual_active_[c] = false;
    handover_offset_[c] = 0.0;
  }
  joint_.clear();
  joint_prediction_valid_ = false;
}

void Regulator::set_shaping(bool on) noexcept {
  if (on == shaping_) return;
  shaping_ = on;
  if (on) {
    shaper_.reset(target_m_);
    return;
  }
  shaper_.set_goal(target_m_);
  shaper_.jump();
}

void Regulator::set_rbfnn(const RbfnnParams& params) {
  // Everything is checked before anything changes: a refused set leaves the current one.
  // (configure_joint's correction differs only in `affine`, which check() does not limit.)
  Rbfnn::check(params);
  JointRbfnn::check(params, preset_.channel_count, preset_.channel_count);
  apply_rbfnn(params);
  // A fresh network hands over from the current estimate, as set_estimator() does.
  restart_learning();
}

void Regulator::apply_rbfnn(const RbfnnParams& params) noexcept {
  for (int c = 0; c < preset_.channel_count; ++c)
    rbfnn_[c].apply(params, rbfnn_input_range_[c].first, rbfnn_input_range_[c].second);
  configure_joint(params);
  rbfnn_params_ = params;
}

void Regulator::restart_learning() noexcept {
  clear_learning();
  for (int c = 0; c < preset_.channel_count; ++c) observer_[c].reset(variable(preset_.channels[c]));
  ++learning_restarts_;
}

void Regulator::set_target(const Vec3& target_m, const JointVars* model_joints) noexcept {
  if (estimator_ == EstimatorKind::kRbfnnResidual || estimator_ == EstimatorKind::kRbfnnJoint) {
    // A network usable at the old target hands over there (bumpless), so that the new target
    // moves theta_hat by what the network says separates the two: the learned feedforward.
    std::array<double, kMaxChannels> feedforward{};
    std::array<bool, kMaxChannels> usable{};
    learned_feedforward(reference(), feedforward, usable);
    hand_over(feedforward, usable);
  }
  target_m_ = target_m;
  joint_prediction_valid_ = false;
  shaper_.set_goal(target_m);
  if (model_joints == nullptr || mapping_ != MappingKind::kJacobian || estimator_ == EstimatorKind::kRbfnn) return;
  // Shaped, once the integral action has learnt something, the model's joints are not jumped to:
  // they would drop it (on fma-2 the tilt of a plane that holds the distal FMA against gravity),
  // and the disturbance estimate (11) of the old plane would land in the new one: that, not the
  // step itself, whips the arm (README, "Reference shaping"). The integral action follows the
  // shaped reference instead, as it follows a path. Fresh from reset there is nothing to lose:
  // the model's joints, and the reference on the target with them.
  if (shaping_ && learnt_) return;
  if (shaping_) shaper_.jump();
  // Feed-forward from the model, then integral action through its Jacobian removes the model's
  // error: without it the estimates can stall at a joint limit on the wrong branch (a straight
  // proximal FMA, where phi moves nothing). A residual estimator's channel whose network is in
  // use keeps its learned feedforward.
  for (int c = 0; c < preset_.channel_count; ++c) {
    const ObserverChannel& ch = preset_.channels[c];
    if (residual_active_[c]) continue;
    const double value = is_theta(ch) ? model_joints->theta_rad[ch.fma] : model_joints->phi_rad[ch.fma];
    observer_[c].reset(value);
    variable(ch) = observer_[c].value();
  }
}

bool Regulator::rbfnn_fitted() const noexcept {
  if (estimator_ == EstimatorKind::kRbfnnJoint) return joint_.fitted();
  for (int c = 0; c < preset_.channel_count; ++c)
    if (!rbfnn_[c].fitted()) return false;
  return true;
}

double& Regulator::variable(const ObserverChannel& c) noexcept {
  return is_theta(c) ? estimate_[c.fma].theta_hat_rad : estimate_[c.fma].phi_hat_rad;
}

int Regulator::saturation_for(const ObserverChannel& c) const noexcept {
  // Raising theta_hat raises u (kp > 0); phi only turns the bending plane.
  return is_theta(c) ? command_.fma[c.fma].saturated : 0;
}

void Regulator::set_estimator(EstimatorKind kind, std::optional<RbfnnSet> set) noexcept {
  if (kind == estimator_ && !set) return;
  estimator_ = kind;
  if (set) apply_rbfnn(rbfnn_sets_[static_cast<std::size_t>(*set)]);
  // A fresh RBFNN runs the integral observer from the current estimate until its first fit,
  // so the switch itself never jumps.
  restart_learning();
}

void Regulator::reset(const Measurement& m) noexcept {
  for (int j = 0; j < preset_.fmas; ++j) {
    estimate_[j] = FmaEstimate{};
    estimate_[j].phi_hat_rad = preset_.fixed_phi_rad[j];
    law_[j].reset();
    command_.fma[j] = FmaCommand{};
  }
  // First the bending planes (from the measured bend), then the in-plane bends relative to them.
  have_prev_frame_ = false;
  update_bending(m);
  for (int c = 0; c < preset_.channel_count; ++c) {
    const ObserverChannel& ch = preset_.channels[c];
    if (is_theta(ch)) continue;
    // The bending plane of a straight FMA is undefined: start from the middle of its range.
    const double measured = estimate_[ch.fma].theta_rad > 0.05
                                ? estimate_[ch.fma].phi_rad
                                : 0.5 * (preset_.limits.phi_min_rad + preset_.limits.phi_max_rad);
    variable(ch) = std::clamp(measured, preset_.limits.phi_min_rad, preset_.limits.phi_max_rad);
  }
  have_prev_frame_ = false;
  update_bending(m);
  if (m.tip[preset_.fmas - 1].position_m.allFinite()) tip_m_ = m.tip[preset_.fmas - 1].position_m;
  for (int c = 0; c < preset_.channel_count; ++c) {
    const ObserverChannel& ch = preset_.channels[c];
    if (is_theta(ch)) {
      const auto [lo, hi] = theta_range(preset_, ch.fma);
      variable(ch) = std::clamp(theta_plane_rad_[ch.fma], lo, hi);
    }
  }
  restart_learning();
  // Start (11) at its equilibrium for the resting arm (u = 0, theta' = 0): whatever bends it
  // now (gravity) is the disturbance, so the first command does not fight it.
  for (int j = 0; j < preset_.fmas; ++j) {
    law_[j].reset(-preset_.model.k * theta_plane_rad_[j] / preset_.model.n);
    estimate_[j].delta_hat = preset_.model.u_unit_kpa * law_[j].delta_hat();
  }
  learnt_ = false;
  const Vec3 tip_m = m.tip[preset_.fmas - 1].position_m;
  shaper_.reset(tip_m.allFinite() ? tip_m : target_m_);
  shaper_.set_goal(target_m_);
}

void Regulator::update_bending(const Measurement& m) noexcept {
  JointVars q;
  std::array<double, kMaxFmas> phi_prev{};
  for (int j = 0; j < preset_.fmas; ++j) phi_prev[j] = estimate_[j].phi_rad;
  bending_from_poses(m.tip, preset_.fmas, preset_.planar, phi_prev, q);
  const double frame_time_s = m.t_s - m.frame_age_s;
  const bool new_frame = m.fresh && (!have_prev_frame_ || frame_time_s > frame_time_prev_s_ + 1e-9);
  for (int j = 0; j < preset_.fmas; ++j) {
    FmaEstimate& e = estimate_[j];
    e.theta_rad = q.theta_rad[j];
    e.phi_rad = q.phi_rad[j];
    // (15) acts in the commanded bending plane: out-of-plane bending (gravity) is a disturbance.
    theta_plane_rad_[j] = preset_.planar ? e.theta_rad : e.theta_rad * std::cos(e.phi_rad - e.phi_hat_rad);
    if (!new_frame) continue;
    if (have_prev_frame_) {
      const double dt = frame_time_s - frame_time_prev_s_;
      const double raw = (theta_plane_rad_[j] - theta_prev_rad_[j]) / dt;
      const double fc = preset_.theta_dot_cutoff_hz;
      const double a = fc > 0.0 ? 1.0 - std::exp(-2.0 * std::numbers::pi * fc * dt) : 1.0;
      theta_plane_dot_[j] += a * (raw - theta_plane_dot_[j]);
    } else {
      theta_plane_dot_[j] = 0.0;
    }
    theta_prev_rad_[j] = theta_plane_rad_[j];
    e.theta_dot_rad_s = theta_plane_dot_[j];
  }
  if (new_frame) {
    frame_time_prev_s_ = frame_time_s;
    have_prev_frame_ = true;
  }
}

void Regulator::integral_rates(const Vec3& error_m, std::array<double, kMaxChannels>& rate) const noexcept {
  const int count = preset_.channel_count;
  rate.fill(0.0);
  if (mapping_ == MappingKind::kDecoupled) {
    // eq. (12), one observer per coordinate; errors in units of the manipulator's length so that
    // kI and sigma are those of the paper's unit-length model.
    for (int c = 0; c < count; ++c) {
      const ObserverChannel& ch = preset_.channels[c];
      rate[c] = gains_.ki * ch.sign * error_m[ch.coordinate] / length_scale_m_;
    }
  } else {
    // Multivariable variant: integral action through the model Jacobian of the regulated
    // coordinates, damped near singular configurations, at the rate kI * sigma_min that the
    // slowest decoupled channel would have.
    // The Jacobian at the estimates, with the bend of an FMA whose plane is regulated kept
    // above phi_gate: at a straight FMA phi moves nothing and the action would stall there.
    JointVars q;
    for (int j = 0; j < preset_.fmas; ++j) {
      q.theta_rad[j] = estimate_[j].theta_hat_rad;
      q.phi_rad[j] = estimate_[j].phi_hat_rad;
    }
    for (int c = 0; c < count; ++c) {
      const ObserverChannel& ch = preset_.channels[c];
      if (!is_theta(ch)) q.theta_rad[ch.fma] = std::max(q.theta_rad[ch.fma], preset_.phi_gate_rad);
    }
    const Eigen::Matrix<double, 3, kMaxChannels> jac = channel_jacobian(chain_, q, preset_.channels, count);
    Eigen::Matrix3d a = Eigen::Matrix3d::Identity();
    Eigen::Vector3d e = Eigen::Vector3d::Zero();
    for (int r = 0; r < count; ++r) {
      const int coordinate = preset_.channels[r].coordinate;
      for (int c = 0; c < count; ++c) a(r, c) = jac(coordinate, c);
      e[r] = error_m[coordinate];
    }
    const double damping = 1e-2 * length_scale_m_;
    Eigen::Matrix3d normal = a.transpose() * a;
    for (int c = 0; c < count; ++c) normal(c, c) += damping * damping;
    const Eigen::Vector3d step = normal.inverse() * (a.transpose() * e);
    for (int c = 0; c < count; ++c) rate[c] = gains_.ki * preset_.sigma_min * step[c];
  }
}

void Regulator::update_integral(const Vec3& error_m, double period_s) noexcept {
  const int count = preset_.channel_count;
  std::array<double, kMaxChannels> rate{};
  integral_rates(error_m, rate);
  for (int c = 0; c < count; ++c) {
    const ObserverChannel& ch = preset_.channels[c];
    if (phi_frozen(ch)) continue;
    observer_[c].update(rate[c], saturation_for(ch), period_s);
    variable(ch) = observer_[c].value();
  }
}

bool Regulator::plane_regulated(int fma) const noexcept {
  for (int c = 0; c < preset_.channel_count; ++c)
    if (!is_theta(preset_.channels[c]) && preset_.channels[c].fma == fma) return true;
  return false;
}

bool Regulator::phi_frozen(const ObserverChannel& c) const noexcept {
  // The bending plane of a nearly straight FMA does not move the tip (sigma ~ 0, outside Lemma
  // 1's sigma > sigma_0): integrating then only winds phi_hat into its limits.
  // The Jacobian variant weighs each variable by its sensitivity already.
  const bool decoupled = mapping_ == MappingKind::kDecoupled || estimator_ == EstimatorKind::kRbfnn;
  return decoupled && !is_theta(c) && std::abs(theta_plane_rad_[c.fma]) < preset_.phi_gate_rad;
}

void Regulator::update_rbfnn(const Measurement& m, const Vec3& tip_m, const Vec3& error_m, double period_s) noexcept {
  for (int c = 0; c < preset_.channel_count; ++c) {
    const ObserverChannel& ch = preset_.channels[c];
    if (m.fresh) {
      // Pairs (coordinate, joint variable) as measured; a straight FMA has no bending plane.
      if (is_theta(ch))
        rbfnn_[c].add(tip_m[ch.coordinate], theta_plane_rad_[ch.fma]);
      else if (estimate_[ch.fma].theta_rad > 0.05)
        rbfnn_[c].add(tip_m[ch.coordinate], estimate_[ch.fma].phi_rad);
    }
    const double wanted = reference()[ch.coordinate];
    const bool usable = rbfnn_params_.interpolate_only ? rbfnn_[c].covers(wanted) : rbfnn_[c].fitted();
    if (usable) {
      const double lo = is_theta(ch) ? theta_range(preset_, ch.fma).first : preset_.limits.phi_min_rad;
      const double hi = is_theta(ch) ? theta_range(preset_, ch.fma).second : preset_.limits.phi_max_rad;
      // The paper's theta_hat = W Phi(x*) has no limit; the clamp belongs to the anti-windup switch.
      const double predicted = rbfnn_[c].predict(wanted);
      const double value = anti_windup_ ? std::clamp(predicted, lo, hi) : predicted;
      variable(ch) = value;
      observer_[c].reset(value);
    } else {
      // Before the first fit (and, for the default set, while the target lies outside the data
      // seen) the integral observer (12) moves the arm and gathers the pairs.
      if (phi_frozen(ch)) continue;
      const double rate = gains_.ki * ch.sign * error_m[ch.coordinate] / length_scale_m_;
      observer_[c].update(rate, saturation_for(ch), period_s);
      variable(ch) = observer_[c].value();
    }
  }
}

void Regulator::learned_feedforward(const Vec3& target, std::array<double, kMaxChannels>& feedforward,
                                    std::array<bool, kMaxChannels>& usable) const noexcept {
  const int count = preset_.channel_count;
  feedforward.fill(0.0);
  usable.fill(false);
  if (estimator_ == EstimatorKind::kRbfnnJoint) {
    JointRbfnn::Input wanted = JointRbfnn::Input::Zero();
    for (int c = 0; c < count; ++c) wanted[c] = target[preset_.channels[c].coordinate];
    JointRbfnn::Output predicted = JointRbfnn::Output::Zero();
    bool use = false;
    if (joint_has_prior_) {
      use = true;
      predicted = joint_prior_.predict(wanted);
      if (joint_.fitted()) predicted += joint_.predict(wanted);
    } else {
      use = rbfnn_params_.interpolate_only ? joint_.covers(wanted) : joint_.fitted();
      if (use) predicted = joint_.predict(wanted);
    }
    for (int c = 0; c < count; ++c) {
      usable[c] = use;
      feedforward[c] = predicted[c];
    }
    return;
  }
  for (int c = 0; c < count; ++c) {
    const double wanted = target[preset_.channels[c].coordinate];
    usable[c] = rbfnn_params_.interpolate_only ? rbfnn_[c].covers(wanted) : rbfnn_[c].fitted();
    feedforward[c] = usable[c] ? rbfnn_[c].predict(wanted) : 0.0;
  }
}

void Regulator::hand_over(const std::array<double, kMaxChannels>& feedforward,
                          const std::array<bool, kMaxChannels>& usable) noexcept {
  bool any = false;
  for (int c = 0; c < preset_.channel_count; ++c) any |= usable[c] && !residual_active_[c];
  if (!any) return;
  // The residual starts at the network's error at the measured pose (what it misses of the arm
  // as it is), not at theta_hat - feedforward: that would keep whatever (12) wound up before the
  // fit. The difference is an offset that decays with handover_s, so theta_hat does not jump.
  std::array<double, kMaxChannels> at_tip{};
  std::array<bool, kMaxChannels> usable_at_tip{};
  learned_feedforward(tip_m_, at_tip, usable_at_tip);
  for (int c = 0; c < preset_.channel_count; ++c) {
    if (!usable[c] || residual_active_[c]) continue;
    const ObserverChannel& ch = preset_.channels[c];
    double measured_error = 0.0;
    if (usable_at_tip[c]) {
      if (is_theta(ch)) {
        const bool joint = estimator_ == EstimatorKind::kRbfnnJoint && plane_regulated(ch.fma);
        measured_error = (joint ? estimate_[ch.fma].theta_rad : theta_plane_rad_[ch.fma]) - at_tip[c];
      } else if (estimate_[ch.fma].theta_rad > 0.05) {
        measured_error = estimate_[ch.fma].phi_rad - at_tip[c];
      }
    }
    residual_[c].reset(measured_error);
    handover_offset_[c] = variable(ch) - feedforward[c] - measured_error;
    residual_active_[c] = true;
  }
}

void Regulator::update_residual(const Measurement& m, const Vec3& tip_m, const Vec3& error_m,
                                double period_s) noexcept {
  const int count = preset_.channel_count;
  const bool joint = estimator_ == EstimatorKind::kRbfnnJoint;
  if (m.fresh) {
    // Pairs (regulated coordinates, joint variables) as measured; a straight FMA has no plane.
    JointRbfnn::Input in = JointRbfnn::Input::Zero();
    JointRbfnn::Output variables = JointRbfnn::Output::Zero();
    bool has_plane = true;
    for (int c = 0; c < count; ++c) {
      const ObserverChannel& ch = preset_.channels[c];
      in[c] = tip_m[ch.coordinate];
      // The joint network learns the bend and its plane together: the measured bend where a
      // channel regulates the plane (its projection on a plane the arm has not reached yet would
      // bias the pair), the in-plane (signed) bend where the plane is fixed.
      if (is_theta(ch) && joint && plane_regulated(ch.fma))
        variables[c] = estimate_[ch.fma].theta_rad;
      else if (is_theta(ch))
        variables[c] = theta_plane_rad_[ch.fma];
      else if (estimate_[ch.fma].theta_rad > 0.05)
        variables[c] = estimate_[ch.fma].phi_rad;
      else
        has_plane = false;
      if (!joint && (is_theta(ch) || estimate_[ch.fma].theta_rad > 0.05)) rbfnn_[c].add(in[c], variables[c]);
    }
    // With the prior, the network learns what the measured arm adds to the model's inverse.
    if (joint && has_plane)
      joint_.add(in, joint_has_prior_ ? JointRbfnn::Output(variables - joint_prior_.predict(in)) : variables);
  }
  std::array<double, kMaxChannels> feedforward{};
  std::array<bool, kMaxChannels> usable{};
  if (joint) {
    // The prediction is kept while the network and the reference stay as they are (a shaped
    // reference moves it every tick until it lands).
    if (!joint_prediction_valid_ || joint_prediction_fit_ != joint_.fits() || joint_prediction_at_m_ != reference()) {
      learned_feedforward(reference(), joint_prediction_, joint_usable_);
      joint_prediction_fit_ = joint_.fits();
      joint_prediction_at_m_ = reference();
      joint_prediction_valid_ = true;
    }
    feedforward = joint_prediction_;
    usable = joint_usable_;
  } else {
    learned_feedforward(reference(), feedforward, usable);
  }
  hand_over(feedforward, usable);
  std::array<double, kMaxChannels> rate{};
  integral_rates(error_m, rate);
  // The residual integrates the error clamped to residual_band (a fraction of the observer
  // length): with the feedforward in place the error of a transient is not a bias, and (12) at
  // full rate would wind up over it as it does without the network.
  std::array<double, kMaxChannels> residual_rate{};
  const double band_m = rbfnn_params_.residual_band * length_scale_m_;
  Vec3 regulated_m = Vec3::Zero();  // the error over the regulated coordinates only
  for (int c = 0; c < count; ++c) regulated_m[preset_.channels[c].coordinate] = error_m[preset_.channels[c].coordinate];
  const double error_norm_m = regulated_m.norm();
  if (error_norm_m > band_m && error_norm_m > 0.0) regulated_m *= band_m / error_norm_m;
  integral_rates(regulated_m, residual_rate);
  const double tau_s = rbfnn_params_.handover_s;
  const double offset_decay = tau_s > 0.0 ? std::max(0.0, 1.0 - period_s / tau_s) : 0.0;
  for (int c = 0; c < count; ++c) {
    const ObserverChannel& ch = preset_.channels[c];
    if (!usable[c]) {
      // No fit yet (or the target lies outside its data): (12) moves the arm and gathers pairs.
      residual_active_[c] = false;
      if (phi_frozen(ch)) continue;
      observer_[c].update(rate[c], saturation_for(ch), period_s);
      variable(ch) = observer_[c].value();
      continue;
    }
    const double lo = is_theta(ch) ? theta_range(preset_, ch.fma).first : preset_.limits.phi_min_rad;
    const double hi = is_theta(ch) ? theta_range(preset_, ch.fma).second : preset_.limits.phi_max_rad;
    residual_[c].set_limits(lo - feedforward[c] - handover_offset_[c], hi - feedforward[c] - handover_offset_[c]);
    if (!phi_frozen(ch)) residual_[c].update(residual_rate[c], saturation_for(ch), period_s);
    handover_offset_[c] *= offset_decay;
    const double value = feedforward[c] + residual_[c].value() + handover_offset_[c];
    variable(ch) = anti_windup_ ? std::clamp(value, lo, hi) : value;
    observer_[c].reset(variable(ch));
  }
}

void fill_sample(Sample& out, std::int64_t seq, double t_s, Mode mode, const Regulator& regulator, const Measurement& m,
                 const Command& command) noexcept {
  const int fmas = regulator.preset().fmas;
  out.seq = seq;
  out.t_s = t_s;
  out.mode = mode;
  out.estimator = regulator.estimator();
  out.tip_m = m.tip[fmas - 1].position_m;
  out.target_m = regulator.target();
  out.fmas = fmas;
  out.fma = regulator.estimates();
  out.command = command.fma;
  out.has_true_tip = m.has_true_tip;
  out.true_tip_m = m.true_tip_m;
}

double sample_effort(const Sample& s) noexcept {
  double effort = 0.0;
  for (int j = 0; j < s.fmas; ++j) effort += s.command[j].u * s.command[j].u;
  return effort;
}

void Regulator::update(const Measurement& m, Command& out) noexcept {
  if (m.hold) {
    // The safety layer holds the pressures while the tracker is stale: nothing is integrated
    // from old frames, and the last command stands.
    out = command_;
    return;
  }
  const double period_s = m.period_s > 0.0 ? m.period_s : preset_.control_period_s;
  if (shaping_) shaper_.advance(period_s);
  update_bending(m);
  const Vec3 tip_m = m.tip[preset_.fmas - 1].position_m;
  if (tip_m.allFinite()) tip_m_ = tip_m;
  Vec3 error_m = reference() - tip_m;
  if (!error_m.allFinite()) error_m.setZero();
  if (estimator_ == EstimatorKind::kIntegral)
    update_integral(error_m, period_s);
  else if (estimator_ == EstimatorKind::kRbfnn)
    update_rbfnn(m, tip_m, error_m, period_s);
  else
    update_residual(m, tip_m, error_m, period_s);
  learnt_ = true;

  const bool chambers = preset_.limits.p_max_kpa > 0.0;
  for (int j = 0; j < preset_.fmas; ++j) {
    FmaEstimate& e = estimate_[j];
    FmaCommand& cmd = command_.fma[j];
    const double unit = preset_.model.u_unit_kpa;
    // The stiffness compensation k theta/n is positive feedback: fed a tracker frame that is
    // tens of ms old it destabilises a light FMA. theta is therefore carried forward to the
    // moment the command takes effect (frame age + the actuation lag) with the filtered theta'.
    const double lead_s = m.frame_age_s + preset_.actuation_lead_s;
    const double theta_now = theta_plane_rad_[j] + theta_plane_dot_[j] * lead_s;
    law_[j].update_estimate(theta_now, theta_plane_dot_[j], cmd.u / unit, period_s);
    const double u = unit * law_[j].input(theta_now, theta_plane_dot_[j], e.theta_hat_rad);
    e.delta_hat = unit * law_[j].delta_hat();
    cmd.phi_rad = e.phi_hat_rad;
    if (chambers) {
      // A negative in-plane moment is the opposite chambers' positive one.
      const double sign = u < 0.0 ? -1.0 : 1.0;
      const double plane = u < 0.0 ? e.phi_hat_rad + std::numbers::pi : e.phi_hat_rad;
      const Allocation alloc = allocate(sign * u, plane, preset_.limits.p_max_kpa);
      cmd.u = sign * alloc.u;
      cmd.pressure_kpa = alloc.pressure_kpa;
      cmd.saturated = alloc.saturated > 0 ? static_cast<int>(sign) : 0;
    } else {
      const double limit = preset_.limits.u_max;
      cmd.u = std::clamp(u, -limit, limit);
      cmd.saturated = u > limit ? 1 : (u < -limit ? -1 : 0);
      cmd.pressure_kpa = {0.0, 0.0, 0.0};
    }
  }
  command_.fmas = preset_.fmas;
  out = command_;
}

}  // namespace softarm::control
