#include "control/types.hpp"

namespace softarm::control {

const char* to_string(Mode mode) noexcept {
  switch (mode) {
    case Mode::kIdle: return "idle";
    case Mode::kRunning: return "running";
    case Mode::kEstop: return "estop";
    case Mode::kFault: return "fault";
  }
  return "idle";
}

const char* to_string(EstimatorKind kind) noexcept {
  switch (kind) {
    case EstimatorKind::kIntegral: return "integral";
    case EstimatorKind::kRbfnn: return "rbfnn";
    case EstimatorKind::kRbfnnResidual: return "rbfnn-residual";
    case EstimatorKind::kRbfnnJoint: return "rbfnn-joint";
  }
  return "integral";
}

std::optional<EstimatorKind> estimator_from_string(std::string_view name) noexcept {
  for (const EstimatorKind kind : kEstimatorKinds)
    if (name == to_string(kind)) return kind;
  return std::nullopt;
}

const char* estimator_names() noexcept { return "integral, rbfnn, rbfnn-residual, rbfnn-joint"; }

const char* to_string(RbfnnSet set) noexcept { return set == RbfnnSet::kPaper ? "paper" : "default"; }

std::optional<RbfnnSet> rbfnn_set_from_string(std::string_view name) noexcept {
  for (const RbfnnSet set : {RbfnnSet::kDefault, RbfnnSet::kPaper})
    if (name == to_string(set)) return set;
  return std::nullopt;
}

}  // namespace softarm::control
