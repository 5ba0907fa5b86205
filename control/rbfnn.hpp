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
  // Throws std::invalid_argument for parameters out of range: check(), then apply().
  void configure(const RbfnnParams& params, double input_lo, double input_hi);
  // Not real-time: throws std::invalid_argument for parameters configure() refuses.
  static void check(const RbfnnParams& params);
  // Real-time (no allocation, no throw): configure() for parameters that passed check().
  void apply(const RbfnnParams& params, double input_lo, double input_hi) noexcept;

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
  Matrix gram_ = Matrix::Zero();    // sum Phi Phi^T over the window
  Vector moment_ = Vector::Zero();  // sum Phi theta over the window
  Vector weights_ = Vector::Zero();
  bool fitted_ = false;
  double fit_lo_ = 0.0;  // input range of the pairs of the last fit
  double fit_hi_ = 0.0;
};

inline constexpr int kMaxJointInputs = 3;
inline constexpr int kMaxJointOutputs = 3;
inline constexpr int kMaxJointGaussians = 64;  // grid of up to 8 x 8 (2 inputs) or 4 x 4 x 4 (3)
inline constexpr int kMaxJointNeurons = kMaxJointGaussians + 1 + kMaxJointInputs;  // + bias, linear

// Multivariable RBFNN (the paper's future work, issue 11 "rbfnn-joint"): one network maps the
// regulated coordinates (x*, y*, z*) to every channel's joint variable, theta_hat = W^T Phi(x*)
// with W an m x outputs matrix. Gaussian centres on a grid over the box of the coordinates'
// reachable ranges, fitted as Rbfnn: least squares with ridge on run-time pairs, first fit after
// b0 pairs, refit every b pairs over a sliding window, normal equations kept incrementally.
// add() costs O(m^2), a refit one m x m factorisation (m <= 68): real-time safe, no allocation.
// The grid a parameter set gives the joint network for `inputs` coordinates (see configure).
struct JointLayout {
  int grid = 1;        // centres per input
  int neurons = 1;     // m: grid^inputs Gaussians, plus bias and linear terms if affine
  double width = 1.0;  // rho
};
JointLayout joint_layout(const RbfnnParams& params, int inputs) noexcept;

class JointRbfnn {
 public:
  using Input = Eigen::Matrix<double, kMaxJointInputs, 1>;
  using Output = Eigen::Matrix<double, kMaxJointOutputs, 1>;
  using Vector = Eigen::Matrix<double, kMaxJointNeurons, 1>;
  using Matrix = Eigen::Matrix<double, kMaxJointNeurons, kMaxJointNeurons>;
  using Moments = Eigen::Matrix<double, kMaxJointNeurons, kMaxJointOutputs>;

  // Not real-time. params: the preset's set (paper or default), read as for Rbfnn with
  // `neurons` centres per input (at most 16, 8 or 4 for 1, 2 or 3 inputs, the grid's bound); a
  // normalised set's width is scaled with the grid's spacing. lo/hi: each input's reachable
  // range. Throws std::invalid_argument for parameters out of range.
  void configure(const RbfnnParams& params, int inputs, int outputs, const Input& lo, const Input& hi);
  // Not real-time: throws std::invalid_argument for what configure() refuses.
  static void check(const RbfnnParams& params, int inputs, int outputs);
  // Real-time (no allocation, no throw): configure() for what passed check().
  void apply(const RbfnnParams& params, int inputs, int outputs, const Input& lo, const Input& hi) noexcept;

  void clear() noexcept;
  // One measured pair; returns true if it triggered a (re)fit.
  bool add(const Input& input, const Output& output) noexcept;

  bool fitted() const noexcept { return fitted_; }
  long pairs_seen() const noexcept { return seen_; }
  long fits() const noexcept { return fits_; }  // counts refits: a prediction cached before is stale
  Output predict(const Input& input) const noexcept;
  // Every input lies within the range of the pairs of the last fit.
  bool covers(const Input& input) const noexcept;

  int inputs() const noexcept { return inputs_; }
  int outputs() const noexcept { return outputs_; }
  int neurons() const noexcept { return neurons_; }  // m, bias and linear terms included
  int grid() const noexcept { return grid_; }        // centres per input
  double width() const noexcept { return width_; }   // rho, normalised units when normalising

 private:
  Vector features(const Input& input) const noexcept;
  void fit() noexcept;

  RbfnnParams params_{};
  int inputs_ = 1;
  int outputs_ = 1;
  int grid_ = 1;
  int gaussians_ = 1;
  int neurons_ = 1;
  double width_ = 1.0;
  Input input_lo_ = Input::Zero();
  Input input_scale_ = Input::Ones();
  Eigen::Matrix<double, kMaxJointInputs, kMaxJointGaussians> centres_ =
      Eigen::Matrix<double, kMaxJointInputs, kMaxJointGaussians>::Zero();
  std::array<Input, kMaxRbfnnWindow> window_in_{};    // ring of inputs, capacity params_.window
  std::array<Output, kMaxRbfnnWindow> window_out_{};  // ring of outputs
  int head_ = 0;
  int stored_ = 0;
  long seen_ = 0;
  long since_fit_ = 0;
  long fits_ = 0;
  Matrix gram_ = Matrix::Zero();      // sum Phi Phi^T over the window
  Moments moment_ = Moments::Zero();  // sum Phi theta^T over the window
  Moments weights_ = Moments::Zero();
  bool fitted_ = false;
  Input fit_lo_ = Input::Zero();  // input box of the pairs of the last fit
  Input fit_hi_ = Input::Zero();
};

}  // namespace softarm::control
