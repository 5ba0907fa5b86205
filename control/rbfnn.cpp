#include "control/rbfnn.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace softarm::control {
namespace {

// What both networks require of a parameter set besides its neurons; `what` names the network.
void check_set(const RbfnnParams& params, const std::string& what) {
  if (params.window < 1 || params.window > kMaxRbfnnWindow)
    throw std::invalid_argument(what + ": window must be in [1, " + std::to_string(kMaxRbfnnWindow) + "]");
  if (params.first_batch < 1 || params.batch < 1) throw std::invalid_argument(what + ": batch sizes must be >= 1");
  if (!(params.width > 0.0) || !std::isfinite(params.width)) throw std::invalid_argument(what + ": width must be > 0");
  if (!(params.ridge >= 0.0)) throw std::invalid_argument(what + ": ridge must be >= 0");
}

}  // namespace

void Rbfnn::check(const RbfnnParams& params) {
  const int max_neurons = params.affine ? kMaxNeurons - 2 : kMaxNeurons;
  if (params.neurons < 1 || params.neurons > max_neurons)
    throw std::invalid_argument("rbfnn: neurons must be in [1, " + std::to_string(max_neurons) + "]");
  check_set(params, "rbfnn");
}

void Rbfnn::configure(const RbfnnParams& params, double input_lo, double input_hi) {
  check(params);
  apply(params, input_lo, input_hi);
}

void Rbfnn::apply(const RbfnnParams& params, double input_lo, double input_hi) noexcept {
  params_ = params;
  input_lo_ = params.normalise ? input_lo : 0.0;
  const double span = input_hi - input_lo;
  input_scale_ = params.normalise && std::abs(span) > 1e-12 ? 1.0 / span : 1.0;
  centres_.setZero();
  for (int j = 0; j < params.neurons; ++j) {
    const double s = params.neurons > 1 ? static_cast<double>(j) / (params.neurons - 1) : 0.5;
    centres_[j] = params.centre_lo + s * (params.centre_hi - params.centre_lo);
  }
  clear();
}

void Rbfnn::clear() noexcept {
  head_ = 0;
  stored_ = 0;
  seen_ = 0;
  since_fit_ = 0;
  gram_.setZero();
  moment_.setZero();
  weights_.setZero();
  fitted_ = false;
}

Rbfnn::Vector Rbfnn::features(double input) const noexcept {
  Vector phi = Vector::Zero();
  const double x = (input - input_lo_) * input_scale_;
  const double inv_two_rho2 = 1.0 / (2.0 * params_.width * params_.width);
  for (int j = 0; j < params_.neurons; ++j) {
    const double d = x - centres_[j];
    phi[j] = std::exp(-d * d * inv_two_rho2);
  }
  if (params_.affine) {
    phi[params_.neurons] = 1.0;
    phi[params_.neurons + 1] = x;
  }
  return phi;
}

bool Rbfnn::add(double input, double output) noexcept {
  if (!std::isfinite(input) || !std::isfinite(output)) return false;
  if (stored_ == params_.window) {  // the oldest pair leaves the window
    const int oldest = head_;
    const Vector phi_old = features(window_in_[oldest]);
    gram_.noalias() -= phi_old * phi_old.transpose();
    moment_ -= phi_old * window_out_[oldest];
    --stored_;
  }
  window_in_[head_] = input;
  window_out_[head_] = output;
  head_ = (head_ + 1) % params_.window;
  ++stored_;
  const Vector phi = features(input);
  gram_.noalias() += phi * phi.transpose();
  moment_ += phi * output;
  ++seen_;
  ++since_fit_;
  const long due = fitted_ ? params_.batch : params_.first_batch;
  if (since_fit_ < due) return false;
  fit();
  return true;
}

void Rbfnn::fit() noexcept {
  // Ridge scaled by the mean diagonal keeps the paper's even, nearly collinear basis solvable.
  const int m = params_.neurons + (params_.affine ? 2 : 0);
  const double scale = gram_.diagonal().head(m).sum() / m + 1e-12;
  Matrix a = gram_;
  for (int j = 0; j < kMaxNeurons; ++j) a(j, j) += j < m ? params_.ridge * scale : 1.0;
  weights_ = a.ldlt().solve(moment_);
  since_fit_ = 0;
  fit_lo_ = window_in_[0];
  fit_hi_ = window_in_[0];
  for (int i = 1; i < stored_; ++i) {
    fit_lo_ = std::min(fit_lo_, window_in_[i]);
    fit_hi_ = std::max(fit_hi_, window_in_[i]);
  }
  fitted_ = weights_.allFinite();
  if (!fitted_) weights_.setZero();
}

double Rbfnn::predict(double input) const noexcept { return weights_.dot(features(input)); }

}  // namespace softarm::control

namespace softarm::control {

JointLayout joint_layout(const RbfnnParams& params, int inputs) noexcept {
  inputs = std::clamp(inputs, 1, kMaxJointInputs);
  // The largest grid per input that keeps grid^inputs within kMaxJointGaussians.
  int cap = 1;
  while (true) {
    int next = 1;
    for (int d = 0; d < inputs; ++d) next *= cap + 1;
    if (next > kMaxJointGaussians) break;
    ++cap;
  }
  JointLayout layout;
  layout.grid = std::clamp(params.neurons, 1, cap);
  int gaussians = 1;
  for (int d = 0; d < inputs; ++d) gaussians *= layout.grid;
  layout.neurons = gaussians + (params.affine ? 1 + inputs : 0);
  // A normalised set's width is a multiple of its centres' spacing: keep that multiple on the
  // coarser grid (the default set: width = spacing).
  layout.width = params.width;
  if (params.normalise && layout.grid > 1 && params.neurons > 1 && layout.grid != params.neurons)
    layout.width = params.width * (params.neurons - 1) / static_cast<double>(layout.grid - 1);
  return layout;
}

void JointRbfnn::check(const RbfnnParams& params, int inputs, int outputs) {
  if (inputs < 1 || inputs > kMaxJointInputs) throw std::invalid_argument("rbfnn-joint: 1 to 3 inputs");
  if (outputs < 1 || outputs > kMaxJointOutputs) throw std::invalid_argument("rbfnn-joint: 1 to 3 outputs");
  if (params.neurons < 1) throw std::invalid_argument("rbfnn-joint: neurons must be >= 1");
  check_set(params, "rbfnn-joint");
}

void JointRbfnn::configure(const RbfnnParams& params, int inputs, int outputs, const Input& lo, const Input& hi) {
  check(params, inputs, outputs);
  apply(params, inputs, outputs, lo, hi);
}

void JointRbfnn::apply(const RbfnnParams& params, int inputs, int outputs, const Input& lo, const Input& hi) noexcept {
  params_ = params;
  inputs_ = inputs;
  outputs_ = outputs;
  const JointLayout layout = joint_layout(params, inputs);
  grid_ = layout.grid;
  gaussians_ = 1;
  for (int d = 0; d < inputs; ++d) gaussians_ *= grid_;
  neurons_ = layout.neurons;
  width_ = layout.width;
  input_lo_.setZero();
  input_scale_.setOnes();
  for (int d = 0; d < inputs; ++d) {
    if (!params.normalise) continue;
    input_lo_[d] = lo[d];
    const double span = hi[d] - lo[d];
    input_scale_[d] = std::abs(span) > 1e-12 ? 1.0 / span : 1.0;
  }
  centres_.setZero();
  for (int j = 0; j < gaussians_; ++j) {
    int rest = j;
    for (int d = 0; d < inputs; ++d) {
      const int k = rest % grid_;
      rest /= grid_;
      const double s = grid_ > 1 ? static_cast<double>(k) / (grid_ - 1) : 0.5;
      centres_(d, j) = params.centre_lo + s * (params.centre_hi - params.centre_lo);
    }
  }
  clear();
}

void JointRbfnn::clear() noexcept {
  head_ = 0;
  stored_ = 0;
  seen_ = 0;
  since_fit_ = 0;
  ++fits_;
  gram_.setZero();
  moment_.setZero();
  weights_.setZero();
  fitted_ = false;
}

JointRbfnn::Vector JointRbfnn::features(const Input& input) const noexcept {
  Vector phi = Vector::Zero();
  Input x = Input::Zero();
  for (int d = 0; d < inputs_; ++d) x[d] = (input[d] - input_lo_[d]) * input_scale_[d];
  const double inv_two_rho2 = 1.0 / (2.0 * width_ * width_);
  for (int j = 0; j < gaussians_; ++j) phi[j] = std::exp(-(x - centres_.col(j)).squaredNorm() * inv_two_rho2);
  if (params_.affine) {
    phi[gaussians_] = 1.0;
    for (int d = 0; d < inputs_; ++d) phi[gaussians_ + 1 + d] = x[d];
  }
  return phi;
}

bool JointRbfnn::add(const Input& input, const Output& output) noexcept {
  if (!input.head(inputs_).allFinite() || !output.head(outputs_).allFinite()) return false;
  if (stored_ == params_.window) {  // the oldest pair leaves the window
    const Vector phi_old = features(window_in_[head_]);
    gram_.selfadjointView<Eigen::Lower>().rankUpdate(phi_old, -1.0);
    moment_.noalias() -= phi_old * window_out_[head_].transpose();
    --stored_;
  }
  window_in_[head_] = input;
  window_out_[head_] = output;
  head_ = (head_ + 1) % params_.window;
  ++stored_;
  const Vector phi = features(input);
  // Only the lower triangle is kept: half the cost of the full outer product.
  gram_.selfadjointView<Eigen::Lower>().rankUpdate(phi, 1.0);
  moment_.noalias() += phi * output.transpose();
  ++seen_;
  ++since_fit_;
  const long due = fitted_ ? params_.batch : params_.first_batch;
  if (since_fit_ < due) return false;
  fit();
  return true;
}

void JointRbfnn::fit() noexcept {
  // As Rbfnn::fit: ridge scaled by the mean diagonal; unused neurons get a unit diagonal.
  const int m = neurons_;
  const double scale = gram_.diagonal().head(m).sum() / m + 1e-12;
  Matrix a = gram_;
  for (int j = 0; j < kMaxJointNeurons; ++j) a(j, j) += j < m ? params_.ridge * scale : 1.0;
  weights_ = a.selfadjointView<Eigen::Lower>().ldlt().solve(moment_);
  since_fit_ = 0;
  ++fits_;
  fit_lo_ = window_in_[0];
  fit_hi_ = window_in_[0];
  for (int i = 1; i < stored_; ++i) {
    fit_lo_ = fit_lo_.cwiseMin(window_in_[i]);
    fit_hi_ = fit_hi_.cwiseMax(window_in_[i]);
  }
  fitted_ = weights_.allFinite();
  if (!fitted_) weights_.setZero();
}

JointRbfnn::Output JointRbfnn::predict(const Input& input) const noexcept {
  Output out = Output::Zero();
  out.head(outputs_) = (weights_.transpose() * features(input)).head(outputs_);
  return out;
}

bool JointRbfnn::covers(const Input& input) const noexcept {
  if (!fitted_) return false;
  for (int d = 0; d < inputs_; ++d)
    if (input[d] < fit_lo_[d] || input[d] > fit_hi_[d]) return false;
  return true;
}

}  // namespace softarm::control
