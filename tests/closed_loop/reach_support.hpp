// Shared by the closed-loop tests: run a preset towards a target and report when the true tip
// (the plant's, noise-free) entered a band around the target for good.
#pragma once

#include <cmath>
#include <limits>

#include "control/kinematics.hpp"
#include "control/presets.hpp"
#include "server/simulation.hpp"
#include "tests/closed_loop/model_tip.hpp"

namespace softarm::testing {

struct ReachOutcome {
  double settle_s = std::numeric_limits<double>::quiet_NaN();  // NaN: not within the band at the end
  double final_error_m = 0.0;                                  // over the regulated coordinates
  double max_error_after_settle_m = 0.0;
};

// Error of the true tip over the regulated coordinates of the preset.
inline double regulated_error(const control::Preset& preset, const control::Vec3& tip, const control::Vec3& target) {
  double sum = 0.0;
  for (int c = 0; c < preset.channel_count; ++c) {
    const int k = preset.channels[c].coordinate;
    sum += (tip[k] - target[k]) * (tip[k] - target[k]);
  }
  return std::sqrt(sum);
}

inline ReachOutcome run_to(server::RunSpec spec, double band_m) {
  server::SimulatedRun run(spec);
  control::Sample s;
  double last_outside_s = 0.0;
  double error = 0.0;
  while (!run.done()) {
    run.step(s);
    error = regulated_error(spec.preset, s.true_tip_m, run.target());
    if (error > band_m) last_outside_s = s.t_s;
  }
  ReachOutcome out;
  out.final_error_m = error;
  if (error <= band_m) out.settle_s = last_outside_s;
  return out;
}

}  // namespace softarm::testing
