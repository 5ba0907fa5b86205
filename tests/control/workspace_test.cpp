// Reachable workspace: targets made by the model inside the joint box are reached, targets
// outside are refused with the nearest point worked out by hand.
//
// One FMA of n = 3 links bends its tip sideways by s(theta) = (L/3) sum_{i=1..3} sin(i theta/3),
// which grows with theta on [0, 1.45] (every i theta/3 < pi/2), so its largest value is
// s_max = s(1.45). 3-D: x = s cos(phi), z = s sin(phi); planar: x = s(theta) with signed theta.
#include "control/workspace.hpp"

#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <limits>

#include "control/presets.hpp"

namespace softarm::control {
namespace {

const double kFmaL = find_preset("fma-1")->model.length_m;  // FMA length of the fma presets

double s_of(double theta, double length_m) {
  return length_m / 3.0 * (std::sin(theta / 3.0) + std::sin(2.0 * theta / 3.0) + std::sin(theta));
}

JointVars vars(double theta1, double phi1, double theta2 = 0.0, double phi2 = 0.0) {
  JointVars q;
  q.theta_rad = {theta1, theta2};
  q.phi_rad = {phi1, phi2};
  return q;
}

TEST(Workspace, RestTip) {
  EXPECT_EQ(rest_tip(*find_preset("paper-sim")), Vec3(0.0, 1.0, 0.0));
  EXPECT_NEAR((rest_tip(*find_preset("fma-1")) - Vec3(0.0, kFmaL, 0.0)).norm(), 0.0, 1e-15);
  EXPECT_NEAR((rest_tip(*find_preset("fma-2")) - Vec3(0.0, 2 * kFmaL, 0.0)).norm(), 0.0, 1e-15);
}

TEST(Workspace, PaperSimInBoxTargetsAreReachedWithTheirJoints) {
  const Preset p = *find_preset("paper-sim");
  const ChainModel c = chain_model(p);
  for (double theta : {-1.45, -0.8, 0.0, 0.3, 1.0, 1.45}) {
    const Vec3 target = tip_position(c, vars(theta, 0.0));
    const Reach r = reach(p, target);
    EXPECT_TRUE(r.reachable) << theta;
    EXPECT_NEAR(r.joints.theta_rad[0], theta, 1e-8);
    EXPECT_LT(r.distance_m, 1e-6);
    EXPECT_NEAR(r.nearest_m.x(), target.x(), 1e-6);
  }
  // Only x is regulated: y and z of the target are ignored; nearest_m has the model's y.
  const Reach r = reach(p, Vec3(0.5, 123.0, -7.0));
  EXPECT_TRUE(r.reachable);
  EXPECT_NEAR(r.nearest_m.x(), 0.5, 1e-6);
  EXPECT_NEAR(r.nearest_m.y(), tip_position(chain_model(p), r.joints).y(), 1e-15);
  EXPECT_EQ(r.nearest_m.z(), 0.0);
}

TEST(Workspace, PaperSimFarTargetIsRefusedAtTheBoundary) {
  // x_max = s(1.45) on a 1 m arm; x* = 2 is out, the nearest x is x_max, distance 2 - x_max.
  const Preset p = *find_preset("paper-sim");
  const double x_max = s_of(1.45, 1.0);
  const Reach r = reach(p, Vec3(2.0, 0.0, 0.0));
  EXPECT_FALSE(r.reachable);
  EXPECT_NEAR(r.joints.theta_rad[0], 1.45, 1e-9);
  EXPECT_NEAR(r.nearest_m.x(), x_max, 1e-9);
  EXPECT_NEAR(r.distance_m, 2.0 - x_max, 1e-9);
  const Reach left = reach(p, Vec3(-2.0, 0.0, 0.0));
  EXPECT_NEAR(left.joints.theta_rad[0], -1.45, 1e-9);
  EXPECT_NEAR(left.distance_m, 2.0 - x_max, 1e-9);
}

TEST(Workspace, Fma1InBoxTargetsReproduceTheJoints) {
  const Preset p = *find_preset("fma-1");
  const ChainModel c = chain_model(p);
  for (double theta : {0.05, 0.4, 0.9, 1.45}) {
    for (double phi : {-1.3, -0.6, 0.0, 0.7, 1.3}) {
      const Vec3 target = tip_position(c, vars(theta, phi));
      const Reach r = reach(p, target);
      EXPECT_TRUE(r.reachable) << theta << " " << phi;
      EXPECT_NEAR(r.joints.theta_rad[0], theta, 1e-7);
      EXPECT_NEAR(r.joints.phi_rad[0], phi, 1e-7);
      EXPECT_NEAR((r.nearest_m - target).norm(), 0.0, 1e-8);
    }
  }
}

TEST(Workspace, Fma1BehindTheBaseIsNearestAtRest) {
  // x* = -1 cm, z* = 0: for s > 0, |(s cos phi + 0.01, s sin phi)|^2 = s^2 + 0.02 s cos(phi) + 1e-4
  // > 1e-4 since cos(phi) >= cos(1.3) > 0, so the straight FMA (s = 0) is nearest, at 1 cm.
  const Preset p = *find_preset("fma-1");
  const Reach r = reach(p, Vec3(-0.01, 0.0, 0.0));
  EXPECT_FALSE(r.reachable);
  EXPECT_NEAR(r.distance_m, 0.01, 1e-9);
  EXPECT_NEAR(r.joints.theta_rad[0], 0.0, 1e-6);
  EXPECT_NEAR((r.nearest_m - Vec3(0.0, kFmaL, 0.0)).norm(), 0.0, 1e-7);
}

TEST(Workspace, Fma1AboveTheSectorIsNearestAtItsCorner) {
  // (x*, z*) = (0, L): the sector's edge phi = 1.3 projects it to a length
  // L cos(pi/2 - 1.3) = 0.964 L > s_max = 0.760 L, so the nearest point is the corner
  // (s_max cos 1.3, s_max sin 1.3) at theta = 1.45, phi = 1.3.
  const Preset p = *find_preset("fma-1");
  const double s_max = s_of(1.45, kFmaL);
  const Vec3 corner(s_max * std::cos(1.3), 0.0, s_max * std::sin(1.3));
  const Reach r = reach(p, Vec3(0.0, 0.0, kFmaL));
  EXPECT_FALSE(r.reachable);
  EXPECT_NEAR(r.joints.theta_rad[0], 1.45, 1e-9);
  EXPECT_NEAR(r.joints.phi_rad[0], 1.3, 1e-9);
  EXPECT_NEAR(r.nearest_m.x(), corner.x(), 1e-10);
  EXPECT_NEAR(r.nearest_m.z(), corner.z(), 1e-10);
  EXPECT_NEAR(r.distance_m, std::hypot(corner.x(), kFmaL - corner.z()), 1e-10);
}

TEST(Workspace, Fma2InBoxTargetsAreReached) {
  const Preset p = *find_preset("fma-2");
  const ChainModel c = chain_model(p);
  for (double t1 : {0.1, 0.7, 1.4}) {
    for (double t2 : {0.0, 0.5, 1.2}) {
      for (double phi : {-1.0, 0.3, 1.2}) {
        const Vec3 target = tip_position(c, vars(t1, phi, t2, 0.0));
        const Reach r = reach(p, target);
        EXPECT_TRUE(r.reachable) << t1 << " " << t2 << " " << phi;
        EXPECT_NEAR((r.nearest_m - target).norm(), 0.0, 1e-7);
        EXPECT_EQ(r.joints.phi_rad[1], p.fixed_phi_rad[1]);
        EXPECT_GE(r.joints.theta_rad[0], p.limits.theta_min_rad);
        EXPECT_LE(r.joints.theta_rad[1], p.limits.theta_max_rad);
      }
    }
  }
  // One with its joints checked: theta1 = 0.7, theta2 = 0.9, phi1 = 0.5.
  const Reach r = reach(p, tip_position(c, vars(0.7, 0.5, 0.9, 0.0)));
  EXPECT_NEAR(r.joints.theta_rad[0], 0.7, 1e-6);
  EXPECT_NEAR(r.joints.theta_rad[1], 0.9, 1e-6);
  EXPECT_NEAR(r.joints.phi_rad[0], 0.5, 1e-6);
}

TEST(Workspace, Fma2FarTargetIsNoCloserThanADenseGrid) {
  // Far above and behind: the nearest point must lie in the box, and no point of a dense grid
  // over the box may be closer than the answer.
  const Preset p = *find_preset("fma-2");
  const ChainModel c = chain_model(p);
  const Vec3 target(-0.05, 0.1, 0.15);
  const Reach r = reach(p, target);
  EXPECT_FALSE(r.reachable);
  EXPECT_NEAR(r.distance_m, (r.nearest_m - target).norm(), 1e-12);
  double best = std::numeric_limits<double>::infinity();
  constexpr int kN = 40;
  for (int i = 0; i <= kN; ++i) {
    for (int j = 0; j <= kN; ++j) {
      for (int k = 0; k <= kN; ++k) {
        const Vec3 tip = tip_position(c, vars(1.45 * i / kN, -1.3 + 2.6 * k / kN, 1.45 * j / kN, 0.0));
        best = std::min(best, (tip - target).norm());
      }
    }
  }
  EXPECT_GT(r.distance_m, 0.0);
  EXPECT_LE(r.distance_m, best + 1e-12);
}

TEST(Workspace, NonFiniteTargetIsRefusedAtRest) {
  const Preset p = *find_preset("fma-1");
  const Reach r = reach(p, Vec3(std::numeric_limits<double>::quiet_NaN(), 0.0, 0.0));
  EXPECT_FALSE(r.reachable);
  EXPECT_EQ(r.nearest_m, rest_tip(p));
  EXPECT_TRUE(std::isinf(r.distance_m));
  EXPECT_FALSE(reach(p, Vec3(0.0, std::numeric_limits<double>::infinity(), 0.0)).reachable);
}

TEST(Workspace, CoordinateRanges) {
  // paper-sim: x over theta in [-1.45, 1.45] is [-s_max, s_max] with s_max = s(1.45) on 1 m.
  const auto [lo, hi] = coordinate_range(*find_preset("paper-sim"), 0);
  EXPECT_NEAR(lo, -s_of(1.45, 1.0), 1e-12);
  EXPECT_NEAR(hi, s_of(1.45, 1.0), 1e-12);
  // fma-1: x in [0, s_max] (theta = 0; theta = 1.45 with phi = 0), z in +-s_max sin(1.3).
  const Preset f1 = *find_preset("fma-1");
  const auto [x_lo, x_hi] = coordinate_range(f1, 0);
  EXPECT_NEAR(x_lo, 0.0, 1e-15);
  EXPECT_NEAR(x_hi, s_of(1.45, kFmaL), 1e-12);
  const auto [z_lo, z_hi] = coordinate_range(f1, 1);
  EXPECT_NEAR(z_lo, -s_of(1.45, kFmaL) * std::sin(1.3), 1e-12);
  EXPECT_NEAR(z_hi, s_of(1.45, kFmaL) * std::sin(1.3), 1e-12);
  // fma-2: y is largest straight (2 L); bent both ways it is lower than straight.
  const Preset f2 = *find_preset("fma-2");
  const auto [y_lo, y_hi] = coordinate_range(f2, 1);
  EXPECT_NEAR(y_hi, 2 * kFmaL, 1e-15);
  EXPECT_LE(y_lo, tip_position(chain_model(f2), vars(1.45, 0.0, 1.45, 0.0)).y() + 1e-15);
  EXPECT_EQ(coordinate_range(f2, 3), (std::pair<double, double>{0.0, 0.0}));
}

TEST(Workspace, SamplesAreReachableAndSpanTheBox) {
  // fma-1: 2 variables, so a square grid; every sample is a target reach() accepts, and the
  // samples span the coordinate ranges (box corners are on the grid).
  const Preset f1 = *find_preset("fma-1");
  const std::vector<Vec3> s1 = workspace_samples(f1, 450);
  ASSERT_EQ(s1.size(), 441u);  // 21 x 21: phi = 0 is on the grid
  double x_hi = -1.0;
  for (std::size_t i = 0; i < s1.size(); i += 37) EXPECT_TRUE(reach(f1, s1[i]).reachable) << i;
  for (const Vec3& p : s1) x_hi = std::max(x_hi, p.x());
  EXPECT_NEAR(x_hi, s_of(1.45, kFmaL), 1e-12);
  // fma-2: 3 variables (theta1, phi1, signed theta2); 6000 allows 18 values each (5832), not 19.
  const Preset f2 = *find_preset("fma-2");
  const std::vector<Vec3> s2 = workspace_samples(f2);
  EXPECT_EQ(s2.size(), 5832u);
  for (std::size_t i = 0; i < s2.size(); i += 511) EXPECT_TRUE(reach(f2, s2[i]).reachable) << i;
  // Never fewer than 2 values per variable.
  EXPECT_EQ(workspace_samples(f2, 1).size(), 8u);
}

TEST(Workspace, FastEnoughToCheckEveryTarget) {
#ifndef NDEBUG
  GTEST_SKIP() << "timing budget applies to optimised builds";
#endif
  const Preset p = *find_preset("fma-2");
  const ChainModel c = chain_model(p);
  const auto start = std::chrono::steady_clock::now();
  constexpr int kCalls = 40;
  for (int i = 0; i < kCalls; ++i) {
    const double f = static_cast<double>(i) / kCalls;
    const Vec3 in = tip_position(c, vars(1.4 * f, -1.2 + 2.4 * f, 1.4 * (1.0 - f), 0.0));
    reach(p, i % 2 == 0 ? in : Vec3(in.x() - 0.05, in.y() + 0.02, in.z() + 0.1 * f));
  }
  const double mean_ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count() / kCalls;
  EXPECT_LT(mean_ms, 5.0);
}

}  // namespace
}  // namespace softarm::control
