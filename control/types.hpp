// Plain data that crosses module boundaries: what the plant measured, what the controller
// commands, what the estimators hold, and one logged sample.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <optional>
#include <string_view>

#include "control/params.hpp"

namespace softarm::control {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;

// Tip pose of one FMA in the base frame (tracker coil on each FMA's tip).
struct Pose {
  Vec3 position_m = Vec3::Zero();
  Mat3 rotation = Mat3::Identity();  // columns: the tip frame's axes; unbent = identity
};

struct Measurement {
  double t_s = 0.0;          // time of the measurement (plant clock)
  double period_s = 0.0;     // measured control period that led to it
  bool fresh = false;        // a new tracker frame arrived since the last read
  double frame_age_s = 0.0;  // age of the newest tracker frame
  int fmas = 1;
  std::array<Pose, kMaxFmas> tip{};                                    // per FMA tip pose, as measured (noise included)
  std::array<std::array<double, kChambers>, kMaxFmas> pressure_kpa{};  // chamber read-back
  bool has_true_tip = false;                                           // simulated plants add the noise-free tip
  Vec3 true_tip_m = Vec3::Zero();
  bool hold = false;  // safety: the tracker is stale; hold, estimators frozen
};

// Output of the controller for one FMA and for the whole manipulator.
struct FmaCommand {
  double u = 0.0;        // control input (model units), after saturation
  double phi_rad = 0.0;  // commanded bending plane
  std::array<double, kChambers> pressure_kpa{};
  int saturated = 0;  // +1 clamped at the top, -1 at the bottom, 0 inside
};

struct Command {
  int fmas = 1;
  std::array<FmaCommand, kMaxFmas> fma{};
};

// What the controller and estimators hold for one FMA at a tick.
struct FmaEstimate {
  double theta_rad = 0.0;        // measured tip rotation relative to the FMA's base
  double phi_rad = 0.0;          // measured bending plane
  double theta_dot_rad_s = 0.0;  // filtered derivative
  double theta_hat_rad = 0.0;    // observer / RBFNN output (target rotation)
  double phi_hat_rad = 0.0;      // target bending plane
  double delta_hat = 0.0;        // G^dagger delta_hat of (11), model units
};

enum class Mode : std::uint8_t { kIdle, kRunning, kEstop, kFault };
// The values are logged (samples, trials): never renumber them.
enum class EstimatorKind : std::uint8_t {
  kIntegral = 0,       // "integral": the integral observer (12)
  kRbfnn = 1,          // "rbfnn": one RBFNN per regulated coordinate (Sect. 4.1)
  kRbfnnResidual = 2,  // "rbfnn-residual": the RBFNNs as feedforward plus integral action (12)
  kRbfnnJoint = 3,     // "rbfnn-joint": one network (x*, y*, z*) -> all channel variables, plus (12)
};
inline constexpr EstimatorKind kEstimatorKinds[] = {EstimatorKind::kIntegral, EstimatorKind::kRbfnn,
                                                    EstimatorKind::kRbfnnResidual, EstimatorKind::kRbfnnJoint};

const char* to_string(Mode mode) noexcept;
const char* to_string(EstimatorKind kind) noexcept;
// The estimator named `name` (as to_string spells it), or nullopt.
std::optional<EstimatorKind> estimator_from_string(std::string_view name) noexcept;
// "integral, rbfnn, rbfnn-residual, rbfnn-joint": for messages that list the names.
const char* estimator_names() noexcept;
// "default", "paper": the API's names of the RBFNN sets.
const char* to_string(RbfnnSet set) noexcept;
// The set named `name` (as to_string spells it), or nullopt.
std::optional<RbfnnSet> rbfnn_set_from_string(std::string_view name) noexcept;
// The estimators that learn an RBFNN (and take the preset's paper/default set).
constexpr bool is_rbfnn(EstimatorKind kind) noexcept { return kind != EstimatorKind::kIntegral; }

// One control tick as logged (SPEC §6 sample columns).
struct Sample {
  std::int64_t seq = 0;
  double t_s = 0.0;
  Mode mode = Mode::kIdle;
  EstimatorKind estimator = EstimatorKind::kIntegral;
  Vec3 tip_m = Vec3::Zero();
  Vec3 target_m = Vec3::Zero();
  int fmas = 1;
  std::array<FmaEstimate, kMaxFmas> fma{};
  std::array<FmaCommand, kMaxFmas> command{};
  bool has_true_tip = false;
  Vec3 true_tip_m = Vec3::Zero();
};

}  // namespace softarm::control
