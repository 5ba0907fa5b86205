// Tip kinematics of the rigid-link model against closed forms worked out by hand.
//
// Link i of n (length L/n) points along cos(i theta/n) e_y + sin(i theta/n) d(phi) in the FMA's
// base frame, d(phi) = (cos phi, 0, sin phi). So one FMA's tip is
//   (L/n) sum_i ( sin(i theta/n) cos phi, cos(i theta/n), sin(i theta/n) sin phi ).
#include "control/kinematics.hpp"

#include <gtest/gtest.h>

#include <Eigen/LU>

#include <cmath>
#include <numbers>

#include "control/presets.hpp"

namespace softarm::control {
namespace {

constexpr double kPi = std::numbers::pi;
constexpr double kSqrt3 = std::numbers::sqrt3;

ChainModel chain(int fmas, bool planar, int n, double length_m) {
  ChainModel c;
  c.fmas = fmas;
  c.planar = planar;
  c.n = n;
  c.length_m.fill(length_m);
  return c;
}

JointVars vars(double theta1, double phi1, double theta2 = 0.0, double phi2 = 0.0) {
  JointVars q;
  q.theta_rad = {theta1, theta2};
  q.phi_rad = {phi1, phi2};
  return q;
}

void expect_vec_near(const Vec3& a, const Vec3& b, double tol) {
  EXPECT_NEAR(a.x(), b.x(), tol);
  EXPECT_NEAR(a.y(), b.y(), tol);
  EXPECT_NEAR(a.z(), b.z(), tol);
}

TEST(ChainModel, FromPresets) {
  const ChainModel sim = chain_model(*find_preset("paper-sim"));
  EXPECT_EQ(sim.fmas, 1);
  EXPECT_TRUE(sim.planar);
  EXPECT_EQ(sim.n, 3);
  EXPECT_DOUBLE_EQ(sim.length_m[0], 1.0);
  const ChainModel two = chain_model(*find_preset("fma-2"));
  EXPECT_EQ(two.fmas, 2);
  EXPECT_FALSE(two.planar);
  EXPECT_DOUBLE_EQ(two.length_m[0], find_preset("fma-2")->model.length_m);
  EXPECT_DOUBLE_EQ(two.length_m[1], find_preset("fma-2")->model.length_m);
}

TEST(BendRotation, IsARotationThatTiltsYTowardsD) {
  for (double phi : {-2.0, -0.5, 0.0, 0.7, kPi / 2.0, 3.0}) {
    for (double theta : {-1.0, 0.0, 0.3, 1.45}) {
      const Mat3 r = bend_rotation(theta, phi);
      EXPECT_LT((r.transpose() * r - Mat3::Identity()).norm(), 1e-14);
      EXPECT_NEAR(r.determinant(), 1.0, 1e-14);
      // R e_y = cos(theta) e_y + sin(theta) d(phi); the axis a(phi) = (sin phi, 0, -cos phi) is fixed.
      const Vec3 d(std::cos(phi), 0.0, std::sin(phi));
      expect_vec_near(r.col(1), std::cos(theta) * Vec3::UnitY() + std::sin(theta) * d, 1e-14);
      const Vec3 a(std::sin(phi), 0.0, -std::cos(phi));
      expect_vec_near(r * a, a, 1e-14);
    }
  }
}

TEST(TipPosition, PlanarOneLinkIsACircle) {
  // n = 1: x = L sin(theta), y = L cos(theta); signed theta bends towards -x.
  const ChainModel c = chain(1, true, 1, 2.0);
  for (double theta : {-1.2, -0.3, 0.0, 0.5, 1.45}) {
    expect_vec_near(tip_position(c, vars(theta, 0.0)), Vec3(2.0 * std::sin(theta), 2.0 * std::cos(theta), 0.0), 1e-14);
  }
}

TEST(TipPosition, PlanarThreeLinksClosedForm) {
  // n = 3, theta = pi/2: links at 30, 60, 90 deg:
  // x = (L/3)(1/2 + sqrt3/2 + 1), y = (L/3)(sqrt3/2 + 1/2 + 0).
  const ChainModel c = chain(1, true, 3, 1.0);
  expect_vec_near(tip_position(c, vars(kPi / 2.0, 0.0)),
                  Vec3((1.5 + kSqrt3 / 2.0) / 3.0, (0.5 + kSqrt3 / 2.0) / 3.0, 0.0), 1e-14);
  // theta = 0: straight, tip at (0, L, 0).
  expect_vec_near(tip_position(c, vars(0.0, 0.0)), Vec3(0.0, 1.0, 0.0), 1e-15);
  // Planar ignores phi.
  expect_vec_near(tip_position(c, vars(0.4, 1.0)), tip_position(c, vars(0.4, 0.0)), 0.0);
}

TEST(TipPosition, ThreeDimensionalBendingPlane) {
  const ChainModel c = chain(1, false, 1, 1.0);
  // phi = 90 deg bends towards +z: tip = (0, cos theta, sin theta).
  expect_vec_near(tip_position(c, vars(0.5, kPi / 2.0)), Vec3(0.0, std::cos(0.5), std::sin(0.5)), 1e-15);
  // phi = 0 bends towards +x like the planar chain.
  expect_vec_near(tip_position(c, vars(0.5, 0.0)), Vec3(std::sin(0.5), std::cos(0.5), 0.0), 1e-15);
  // phi = 180 deg towards -x.
  expect_vec_near(tip_position(c, vars(0.5, kPi)), Vec3(-std::sin(0.5), std::cos(0.5), 0.0), 1e-15);
}

TEST(TipPoses, PlanarTwoFmasUndoTheBend) {
  // n = 1, theta1 = pi/2: FMA 1's tip at (L, 0, 0) pointing along +x. theta2 = -pi/2 bends
  // back: local tip (-L, 0, 0), which FMA 1's tip frame maps to (0, L, 0). Tip (L, L, 0), frame I.
  const ChainModel c = chain(2, true, 1, 1.0);
  std::array<Pose, kMaxFmas> poses;
  tip_poses(c, vars(kPi / 2.0, 0.0, -kPi / 2.0, 0.0), poses);
  expect_vec_near(poses[0].position_m, Vec3(1.0, 0.0, 0.0), 1e-15);
  expect_vec_near(poses[0].rotation.col(1), Vec3(1.0, 0.0, 0.0), 1e-15);
  expect_vec_near(poses[1].position_m, Vec3(1.0, 1.0, 0.0), 1e-15);
  EXPECT_LT((poses[1].rotation - Mat3::Identity()).norm(), 1e-15);
}

TEST(TipPoses, ThreeDimensionalTwoFmasThreeLinks) {
  // n = 3, L = 1. FMA 1: theta = pi/2, phi = pi/2 (towards +z): tip1 = (0, B, A) with
  // A = (1/2 + sqrt3/2 + 1)/3, B = (sqrt3/2 + 1/2 + 0)/3; its frame is the rotation about +x by
  // pi/2 (x -> x, y -> z, z -> -y). FMA 2: theta = pi/2, phi = 0: local tip (A, B, 0) -> (A, 0, B).
  // Tip = (A, B, A + B).
  const double a = (1.5 + kSqrt3 / 2.0) / 3.0;
  const double b = (0.5 + kSqrt3 / 2.0) / 3.0;
  const ChainModel c = chain(2, false, 3, 1.0);
  std::array<Pose, kMaxFmas> poses;
  tip_poses(c, vars(kPi / 2.0, kPi / 2.0, kPi / 2.0, 0.0), poses);
  expect_vec_near(poses[0].position_m, Vec3(0.0, b, a), 1e-15);
  expect_vec_near(poses[1].position_m, Vec3(a, b, a + b), 1e-15);
  expect_vec_near(tip_position(c, vars(kPi / 2.0, kPi / 2.0, kPi / 2.0, 0.0)), Vec3(a, b, a + b), 1e-15);
  // The tip axis of FMA 2: FMA 2's local axis is +x, mapped to world +x.
  expect_vec_near(poses[1].rotation.col(1), Vec3(1.0, 0.0, 0.0), 1e-15);
}

TEST(TipPoses, OneFmaLeavesTheSecondAtDefault) {
  std::array<Pose, kMaxFmas> poses;
  poses[1].position_m = Vec3(9.0, 9.0, 9.0);
  tip_poses(chain(1, false, 3, 1.0), vars(0.3, 0.2), poses);
  EXPECT_EQ(poses[1].position_m, Vec3::Zero());
}

TEST(BendingFromPoses, InvertsTipPosesThreeDimensional) {
  const ChainModel c = chain(2, false, 3, 0.03);
  for (double t1 : {0.05, 0.6, 1.45}) {
    for (double p1 : {-1.3, 0.0, 0.9, 2.5}) {
      for (double t2 : {0.1, 1.0}) {
        for (double p2 : {-0.4, 1.2}) {
          std::array<Pose, kMaxFmas> poses;
          tip_poses(c, vars(t1, p1, t2, p2), poses);
          JointVars out;
          bending_from_poses(poses, 2, false, {0.0, 0.0}, out);
          EXPECT_NEAR(out.theta_rad[0], t1, 1e-12);
          EXPECT_NEAR(out.phi_rad[0], p1, 1e-12);
          EXPECT_NEAR(out.theta_rad[1], t2, 1e-12);
          EXPECT_NEAR(out.phi_rad[1], p2, 1e-12);
        }
      }
    }
  }
}

TEST(BendingFromPoses, InvertsTipPosesPlanarSigned) {
  const ChainModel c = chain(2, true, 3, 1.0);
  for (double t1 : {-1.4, -0.2, 0.0, 0.7}) {
    for (double t2 : {-0.9, 0.3, 1.45}) {
      std::array<Pose, kMaxFmas> poses;
      tip_poses(c, vars(t1, 0.0, t2, 0.0), poses);
      JointVars out;
      bending_from_poses(poses, 2, true, {0.5, 0.5}, out);
      EXPECT_NEAR(out.theta_rad[0], t1, 1e-14);
      EXPECT_NEAR(out.theta_rad[1], t2, 1e-14);
      EXPECT_EQ(out.phi_rad[0], 0.0);
      EXPECT_EQ(out.phi_rad[1], 0.0);
    }
  }
}

TEST(BendingFromPoses, StraightKeepsThePreviousPlane) {
  std::array<Pose, kMaxFmas> poses;  // identity rotations: unbent
  JointVars out;
  bending_from_poses(poses, 2, false, {0.4, -0.7}, out);
  EXPECT_EQ(out.theta_rad[0], 0.0);
  EXPECT_EQ(out.phi_rad[0], 0.4);
  EXPECT_EQ(out.phi_rad[1], -0.7);
  // A tiny bend keeps its precision (acos would round it to 0).
  tip_poses(chain(1, false, 3, 1.0), vars(1e-9, 1.0), poses);
  bending_from_poses(poses, 1, false, {0.4, 0.0}, out);
  EXPECT_NEAR(out.theta_rad[0], 1e-9, 1e-20);
  EXPECT_EQ(out.phi_rad[0], 0.4);
}

TEST(ChannelJacobian, MatchesAnalyticForOneLink) {
  // n = 1: tip = L (sin t cos p, cos t, sin t sin p);
  // d/dt = L (cos t cos p, -sin t, cos t sin p), d/dp = L sin t (-sin p, 0, cos p).
  const double length = 0.03;
  const double t = 0.8;
  const double p = 0.4;
  std::array<ObserverChannel, kMaxChannels> channels{};
  channels[0] = ObserverChannel{ObserverChannel::Variable::kTheta, 0, 0, 1.0};
  channels[1] = ObserverChannel{ObserverChannel::Variable::kPhi, 0, 2, 1.0};
  const auto j = channel_jacobian(chain(1, false, 1, length), vars(t, p), channels, 2);
  const Vec3 dt = length * Vec3(std::cos(t) * std::cos(p), -std::sin(t), std::cos(t) * std::sin(p));
  const Vec3 dp = length * std::sin(t) * Vec3(-std::sin(p), 0.0, std::cos(p));
  expect_vec_near(j.col(0), dt, 1e-9 * length);
  expect_vec_near(j.col(1), dp, 1e-9 * length);
  EXPECT_EQ(j.col(2), Vec3::Zero());
}

TEST(ChannelJacobian, PlanarOneLinkAndSecondFma) {
  // Planar n = 1, L = 1: d/dtheta (sin t, cos t) = (cos t, -sin t).
  std::array<ObserverChannel, kMaxChannels> channels{};
  channels[0] = ObserverChannel{ObserverChannel::Variable::kTheta, 0, 0, 1.0};
  const auto j = channel_jacobian(chain(1, true, 1, 1.0), vars(-0.6, 0.0), channels, 1);
  expect_vec_near(j.col(0), Vec3(std::cos(-0.6), -std::sin(-0.6), 0.0), 1e-9);
  // Two planar links of FMA 2 rotate about FMA 1's tip: with theta1 = 0 the second FMA's
  // column is d/dtheta2 of (L sin t2, L + L cos t2) = (L cos t2, -L sin t2).
  channels[1] = ObserverChannel{ObserverChannel::Variable::kTheta, 1, 1, -1.0};
  const auto j2 = channel_jacobian(chain(2, true, 1, 1.0), vars(0.0, 0.0, 0.5, 0.0), channels, 2);
  expect_vec_near(j2.col(0), Vec3(1.0 + std::cos(0.5), -std::sin(0.5), 0.0), 1e-9);
  expect_vec_near(j2.col(1), Vec3(std::cos(0.5), -std::sin(0.5), 0.0), 1e-9);
}

}  // namespace
}  // namespace softarm::control
