// Targets the tests know are reachable: the model's tip for joint variables inside a preset's
// box (control/ only, so any test executable can use it).
#pragma once

#include "control/kinematics.hpp"
#include "control/params.hpp"

namespace softarm::testing {

inline control::Vec3 model_tip(const control::Preset& preset, double theta1, double phi1, double theta2 = 0.0) {
  control::JointVars q;
  q.theta_rad[0] = theta1;
  q.phi_rad[0] = phi1;
  q.theta_rad[1] = theta2;
  q.phi_rad[1] = preset.fixed_phi_rad[1];
  return control::tip_position(control::chain_model(preset), q);
}

}  // namespace softarm::testing
