#include "control/rbfnn.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace softarm::control {

void Rbfnn::configure(const RbfnnParams& params, double input_lo, double input_hi) {
  const int max_neurons = params.affine ? kMaxNeurons - 2 : kMaxNeurons;
  if (params.neurons < 1 || params.neurons > max_neurons)
    throw std::invalid_argument("rbfnn: neurons must be in [1, " + std::to_string(max_neurons) + "]");
  if (params.window < 1 || params.window > kMaxRbfnnWindow)
    throw std::invalid_argument("rbfnn: window must be in [1, " + std::to_string(kMaxRbfnnWindow) + "]");
  if (params.first_batch < 1 || params.batch < 1)
    throw std::invalid_argument("rbfnn: batch sizes must be >= 1");
  if (!(params.width > 0.0) || !std::isfinite(params.width))
    throw std::invalid_argument("rbfnn: width must be > 0");
  if (!(params.ridge >= 0.0)) throw std::invalid_argument("rbfnn: ridge must be >= 0");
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
