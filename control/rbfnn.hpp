// RBFNN estimator of one inverse map coordinate -> joint variable (Sect. 4.1): a Gaussian
// hidden layer phi_j(x) = exp(-|x - c_j|^2 / (2 rho^2)) (our default set adds a bias and a
// linear term) and output theta_hat = W Phi(x*), with W
// fitted by least squares on (x, theta) pairs gathered at run time: the first fit after b0
// pairs, then a refit every b pairs over a sliding window.
//
// The sums of the normal equations are kept incrementally (a pair in, the oldest pair out), so
// add() costs O(m^2) and a refit solves one m x m system: real-time safe, no allocation.
#pragma once

#include <Eigen/Core>
#include <array>

#include "control/params.hpp"

namespace softarm::control {

class Rbfnn {
 public:
  using Vector = Eigen::Matrix<double, kMaxNeurons, 1>;
  using Matrix = Eigen::Matrix<double, kMaxNeurons, kMaxNeurons>;

  // Not real-time. input_lo/hi: the coordinate's reachable range, used when params.normalise.
  // Throws std::invalid_argument for parameters out of range.
  void configure(const RbfnnParams& params, double input_lo, double input_hi);

  // Forget every pair and the fit.
  void clear() noexcept;

  // One measured pair; returns true if it triggered a (re)fit.
  bool add(double input, double output) noexcept;

  bool fitted() const noexcept { return fitted_; }
  long pairs_seen() const noexcept { return seen_; }
  double predict(double input) const noexcept;
  // The input lies within the range of the pairs of the last fit.
  bool covers(double input) const noexcept { return fitted_ && input >= fit_lo_ && input <= fit_hi_; }

  const RbfnnParams& params() const noexcept { return params_; }

 private:
  Vector features(double input) const noexcept;  // Phi(x), unused entries are 0
  void fit() noexcept;

  RbfnnParams params_{};
  double input_lo_ = 0.0;
  double input_scale_ = 1.0;
  Vector centres_ = Vector::Zero();
  std::array<double, kMaxRbfnnWindow> window_in_{};   // ring of inputs, capacity params_.window
  std::array<double, kMaxRbfnnWindow> window_out_{};  // ring of outputs
  int head_ = 0;
  int stored_ = 0;
  long seen_ = 0;
  long since_fit_ = 0;
  Matrix gram_ = Matrix::Zero();   // sum Phi Phi^T over the window
  Vector moment_ = Vector::Zero(); // sum Phi theta over the window
  Vector weights_ = Vector::Zero();
  bool fitted_ = false;
  double fit_lo_ = 0.0;            // input range of the pairs of the last fit
  double fit_hi_ = 0.0;
};

}  // namespace softarm::control
