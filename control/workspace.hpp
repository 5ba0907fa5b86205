// Reachable workspace of a preset's regulated coordinates: which targets the channels of
// Preset::channels can reach within the joint limits, and the nearest reachable point otherwise.
// Not real-time (allocation-free in practice, but multi-start search, ~ms per call): call it when
// a target is set, not in the control loop.
#pragma once

#include <array>
#include <utility>
#include <vector>

#include "control/kinematics.hpp"
#include "control/params.hpp"
#include "control/types.hpp"

namespace softarm::control {

struct Reach {
  bool reachable = false;         // the regulated coordinates of the target are attainable
  Vec3 nearest_m = Vec3::Zero();  // model tip closest to the target in the regulated coordinates
                                  // (the target itself when reachable, up to the tolerance);
                                  // unregulated coordinates take the model's value there
  JointVars joints{};             // joint variables that give nearest_m (unregulated phi = fixed_phi_rad)
  double distance_m = 0.0;        // distance from the target to nearest_m over the regulated coordinates
};

// Box-constrained least squares over the channel variables: theta_j in [theta_min, theta_max],
// phi_j in [phi_min, phi_max]; theta of FMAs without a channel is 0 and phi of FMAs without a phi
// channel is preset.fixed_phi_rad[j]. Reachable when the residual is below kReachTolerance times
// the total arm length. A non-finite target is not reachable; nearest_m is then rest_tip(preset)
// and distance_m is +inf (callers should still reject non-finite input before asking).
Reach reach(const Preset& preset, const Vec3& target_m);

// Relative tolerance of reach(): residual < kReachTolerance * total length (1 um on a 1 m arm,
// 0.03 um on a 30 mm FMA).
inline constexpr double kReachTolerance = 1e-6;

// Targets this close to the reachable set (over the regulated coordinates) are accepted and
// regulated to the nearest reachable point (issue 10): 0.1 mm, below the Aurora's accuracy
// (about 0.5 mm RMS), so a point read off the workspace and rounded (6 decimals of a metre) is
// never refused.
inline constexpr double kTargetTolerance_m = 1e-4;

// Tip of the last FMA with every theta = 0 (the straight manipulator: (0, n_fmas * L, 0)).
Vec3 rest_tip(const Preset& preset);

// Smallest and largest value of channel `channel`'s coordinate over the joint box, from a grid
// (used to normalise the RBFNN inputs). Returns {0, 0} for a channel index out of range.
std::pair<double, double> coordinate_range(const Preset& preset, int channel);
// coordinate_range of every channel (index c < channel_count; {0, 0} beyond), from one pass over
// the grid.
std::array<std::pair<double, double>, kMaxChannels> coordinate_ranges(const Preset& preset);

// Model tip positions on a grid over the same joint box as reach() (the same number of values of
// each channel variable, box corners included): a sample of the reachable workspace, e.g. for
// drawing it. At most max_points points, and at least 2 values per variable.
std::vector<Vec3> workspace_samples(const Preset& preset, int max_points = 6000);

}  // namespace softarm::control
