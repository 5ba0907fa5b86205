// Eq. (1) and its inverse against values worked out by hand.
//
// Chamber directions e1 = (1/2, sqrt3/2), e2 = (1/2, -sqrt3/2), e3 = (-1, 0) in the (x, z) plane
// of the FMA base. u^2 = (P1-P2)^2 + (P1-P3)^2 + (P3-P2)^2 and phi = atan2(sqrt3(P1-P2), P1+P2-2P3).
#include "control/pressure.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>

namespace softarm::control {
namespace {

constexpr double kPi = std::numbers::pi;
constexpr double kDeg = kPi / 180.0;

TEST(InputFromPressures, SingleChamberOneBendsTowardsPlus60) {
  // (100, 0, 0): u^2 = 100^2 + 100^2 + 0 -> u = 100 sqrt2; phi = atan2(100 sqrt3, 100) = 60 deg.
  const PolarInput in = input_from_pressures({100.0, 0.0, 0.0});
  EXPECT_NEAR(in.u, 100.0 * std::numbers::sqrt2, 1e-12);
  EXPECT_NEAR(in.phi_rad, 60.0 * kDeg, 1e-12);
}

TEST(InputFromPressures, SingleChamberTwoBendsTowardsMinus60) {
  // (0, 100, 0): phi = atan2(-100 sqrt3, 100) = -60 deg; u = 100 sqrt2.
  const PolarInput in = input_from_pressures({0.0, 100.0, 0.0});
  EXPECT_NEAR(in.u, 100.0 * std::numbers::sqrt2, 1e-12);
  EXPECT_NEAR(in.phi_rad, -60.0 * kDeg, 1e-12);
}

TEST(InputFromPressures, SingleChamberThreeBendsTowards180) {
  // (0, 0, 100): phi = atan2(0, -200) = +pi (not -pi: the range is (-pi, pi]).
  const PolarInput in = input_from_pressures({0.0, 0.0, 100.0});
  EXPECT_NEAR(in.u, 100.0 * std::numbers::sqrt2, 1e-12);
  EXPECT_DOUBLE_EQ(in.phi_rad, kPi);
}

TEST(InputFromPressures, ChambersOneAndTwoBendTowardsZero) {
  // P1 = P2 = 100, P3 = 0: u^2 = 0 + 100^2 + 100^2 -> 100 sqrt2; phi = atan2(0, 200) = 0.
  const PolarInput in = input_from_pressures({100.0, 100.0, 0.0});
  EXPECT_NEAR(in.u, 100.0 * std::numbers::sqrt2, 1e-12);
  EXPECT_NEAR(in.phi_rad, 0.0, 1e-12);
}

TEST(InputFromPressures, CommonModeIsInvisible) {
  // Equal pressures: no bending at all, phi reported as 0.
  const PolarInput in = input_from_pressures({70.0, 70.0, 70.0});
  EXPECT_EQ(in.u, 0.0);
  EXPECT_EQ(in.phi_rad, 0.0);
  // Adding 30 kPa to every chamber of (100, 0, 0) changes nothing.
  const PolarInput a = input_from_pressures({100.0, 0.0, 0.0});
  const PolarInput b = input_from_pressures({130.0, 30.0, 30.0});
  EXPECT_NEAR(a.u, b.u, 1e-12);
  EXPECT_NEAR(a.phi_rad, b.phi_rad, 1e-12);
}

TEST(InputFromPressures, UIsSqrt2TimesVectorSum) {
  // (30, 50, 80): S = 30 e1 + 50 e2 + 80 e3 = (40 - 80, sqrt3/2 (30 - 50)) = (-40, -10 sqrt3),
  // |S|^2 = 1600 + 300 = 1900; u^2 = 20^2 + 50^2 + 30^2 = 3800 = 2 |S|^2.
  const PolarInput in = input_from_pressures({30.0, 50.0, 80.0});
  EXPECT_NEAR(in.u, std::sqrt(3800.0), 1e-12);
  EXPECT_NEAR(in.phi_rad, std::atan2(-10.0 * std::numbers::sqrt3, -40.0), 1e-12);
}

TEST(MaxInput, ChamberDirectionsAndMidways) {
  // phi = 60 deg: cosines (1, -1/2, -1/2), spread 3/2: a_max = p_max / 1.5,
  // u_max = 3 a / sqrt2 = sqrt2 p_max -- one chamber at p_max, the others at 0 (as (100,0,0) above).
  EXPECT_NEAR(max_input(60.0 * kDeg, 100.0), 100.0 * std::numbers::sqrt2, 1e-12);
  EXPECT_NEAR(max_input(0.0, 100.0), 100.0 * std::numbers::sqrt2, 1e-12);
  EXPECT_NEAR(max_input(kPi, 100.0), 100.0 * std::numbers::sqrt2, 1e-12);
  // phi = 90 deg: cosines (cos30, cos150, cos(-90)) = (sqrt3/2, -sqrt3/2, 0), spread sqrt3:
  // u_max = 3 p_max / (sqrt2 sqrt3) = sqrt(3/2) p_max.
  EXPECT_NEAR(max_input(90.0 * kDeg, 100.0), 100.0 * std::sqrt(1.5), 1e-12);
  EXPECT_EQ(max_input(0.3, 0.0), 0.0);
  EXPECT_EQ(max_input(0.3, -5.0), 0.0);
}

TEST(Allocate, SingleChamberAtItsDirection) {
  // u = 100 sqrt2 towards 60 deg: a = sqrt2 u / 3 = 200/3, cosines (1, -1/2, -1/2),
  // c = 100/3: P = (100, 0, 0).
  const Allocation a = allocate(100.0 * std::numbers::sqrt2, 60.0 * kDeg, 150.0);
  EXPECT_NEAR(a.pressure_kpa[0], 100.0, 1e-12);
  EXPECT_NEAR(a.pressure_kpa[1], 0.0, 1e-12);
  EXPECT_NEAR(a.pressure_kpa[2], 0.0, 1e-12);
  EXPECT_EQ(a.saturated, 0);
}

TEST(Allocate, RoundTripOverAGrid) {
  constexpr double kPmax = 150.0;
  for (int ip = -180; ip <= 180; ip += 5) {
    const double phi = ip * kDeg;
    const double u_max = max_input(phi, kPmax);
    for (int k = 1; k <= 20; ++k) {
      const double u = k == 20 ? u_max : u_max * k / 20.0;
      const Allocation a = allocate(u, phi, kPmax);
      ASSERT_EQ(a.saturated, 0) << "phi " << ip << " k " << k;
      EXPECT_DOUBLE_EQ(a.u, u);
      double lowest = kPmax;
      for (double p : a.pressure_kpa) {
        EXPECT_GE(p, 0.0);
        EXPECT_LE(p, kPmax);
        lowest = std::min(lowest, p);
      }
      EXPECT_EQ(lowest, 0.0);  // least common mode
      const PolarInput back = input_from_pressures(a.pressure_kpa);
      EXPECT_NEAR(back.u, u, 1e-12 * kPmax);
      // Compare angles on the circle (-180 and 180 are the same plane).
      EXPECT_NEAR(std::remainder(back.phi_rad - phi, 2.0 * kPi), 0.0, 1e-12);
    }
  }
}

TEST(Allocate, AtTheLimitTheTopChamberIsAtPmax) {
  const double phi = 90.0 * kDeg;
  const Allocation a = allocate(max_input(phi, 100.0), phi, 100.0);
  EXPECT_EQ(a.saturated, 0);
  // phi = 90: cosines (sqrt3/2, -sqrt3/2, 0): P = (100, 0, 50).
  EXPECT_NEAR(a.pressure_kpa[0], 100.0, 1e-12);
  EXPECT_NEAR(a.pressure_kpa[1], 0.0, 1e-12);
  EXPECT_NEAR(a.pressure_kpa[2], 50.0, 1e-12);
}

TEST(Allocate, ClampsAboveKeepingPhi) {
  const double phi = 20.0 * kDeg;
  const Allocation a = allocate(1000.0, phi, 100.0);
  EXPECT_EQ(a.saturated, +1);
  EXPECT_NEAR(a.u, max_input(phi, 100.0), 1e-12);
  const PolarInput back = input_from_pressures(a.pressure_kpa);
  EXPECT_NEAR(back.phi_rad, phi, 1e-12);
  EXPECT_NEAR(back.u, a.u, 1e-10);
  EXPECT_NEAR(*std::max_element(a.pressure_kpa.begin(), a.pressure_kpa.end()), 100.0, 1e-12);
  EXPECT_TRUE(std::isfinite(allocate(std::numeric_limits<double>::infinity(), phi, 100.0).u));
}

TEST(Allocate, ClampsBelowToZero) {
  const Allocation a = allocate(-5.0, 0.4, 100.0);
  EXPECT_EQ(a.saturated, -1);
  EXPECT_EQ(a.u, 0.0);
  for (double p : a.pressure_kpa) EXPECT_EQ(p, 0.0);
}

TEST(Allocate, ZeroInputIsVentedAndNotSaturated) {
  const Allocation a = allocate(0.0, 1.0, 100.0);
  EXPECT_EQ(a.saturated, 0);
  for (double p : a.pressure_kpa) EXPECT_EQ(p, 0.0);
}

TEST(Allocate, NoPressureRangeGivesZeros) {
  // paper-sim has no chambers (p_max = 0).
  Allocation a = allocate(3.0, 0.0, 0.0);
  EXPECT_EQ(a.saturated, +1);
  EXPECT_EQ(a.u, 0.0);
  for (double p : a.pressure_kpa) EXPECT_EQ(p, 0.0);
  EXPECT_EQ(allocate(-3.0, 0.0, 0.0).saturated, -1);
  EXPECT_EQ(allocate(0.0, 0.0, 0.0).saturated, 0);
}

TEST(Allocate, NonFiniteRequestVents) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  for (const Allocation& a : {allocate(nan, 0.0, 100.0), allocate(10.0, nan, 100.0)}) {
    EXPECT_NE(a.saturated, 0);
    EXPECT_EQ(a.u, 0.0);
    for (double p : a.pressure_kpa) EXPECT_EQ(p, 0.0);
  }
}

}  // namespace
}  // namespace softarm::control
