// Tip kinematics of the controller's rigid-link model (2): each FMA is n equal links joined by
// n virtual joints that share its tip rotation equally (q_i = theta/n, constant curvature),
// bending in the plane phi of its own base frame.
//
// Frames (SPEC §2): the base of FMA 1 is the world origin, the unbent manipulator points along
// +y, +z is up. In an FMA's base frame, bending by theta in plane phi rotates the link axis
// (local y) about a(phi) = sin(phi) x - cos(phi) z, towards d(phi) = cos(phi) x + sin(phi) z.
// FMA j+1's base frame is FMA j's tip frame. Planar chains (paper-sim) bend in the x-y plane
// with signed theta and phi = 0.
#pragma once

#include <array>
#include <vector>

#include "control/params.hpp"
#include "control/types.hpp"

namespace softarm::control {

struct ChainModel {
  int fmas = 1;
  bool planar = true;
  int n = 3;                                // links per FMA
  std::array<double, kMaxFmas> length_m{};  // per FMA
};

ChainModel chain_model(const Preset& preset);

struct JointVars {
  std::array<double, kMaxFmas> theta_rad{};  // tip rotation of FMA j relative to its base
  std::array<double, kMaxFmas> phi_rad{};    // bending plane of FMA j in its base frame
};

// Rotation by angle (rad) about a(phi): the bend of an FMA in its base frame.
Mat3 bend_rotation(double theta_rad, double phi_rad) noexcept;

// Tip pose of every FMA in the base frame.
void tip_poses(const ChainModel& chain, const JointVars& q, std::array<Pose, kMaxFmas>& out) noexcept;

// Tip of the last FMA.
Vec3 tip_position(const ChainModel& chain, const JointVars& q) noexcept;

// Joint points of every FMA, base frame: [base, p1, ..., tip] per FMA (n + 1 points each), the
// curve the dashboard draws (web/js/kinematics.js backbone()) and the scene's lines. Allocates:
// not for the control loop.
std::vector<std::vector<Vec3>> backbone_points(const ChainModel& chain, const JointVars& q);

// (theta_j, phi_j) of each FMA from measured tip poses: the relative rotation of its tip with
// respect to its base (FMA j's base = FMA j-1's tip pose). 3-D: theta = angle between the tip
// axis and the base's y axis (>= 0), phi = atan2(z, x) of the tip axis in the base frame
// (kept at phi_prev when theta is ~0). Planar: signed rotation about -z, phi = 0.
void bending_from_poses(const std::array<Pose, kMaxFmas>& tips, int fmas, bool planar,
                        const std::array<double, kMaxFmas>& phi_prev, JointVars& out) noexcept;

// d tip / d (variables of the channels), 3 x channel_count, by central differences.
Eigen::Matrix<double, 3, kMaxChannels> channel_jacobian(const ChainModel& chain, const JointVars& q,
                                                        const std::array<ObserverChannel, kMaxChannels>& channels,
                                                        int channel_count) noexcept;

}  // namespace softarm::control
