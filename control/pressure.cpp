// Eq. (1) and its inverse. With e_i the unit vector of chamber i's bending direction
// (+60 deg, -60 deg, 180 deg), S = sum P_i e_i has x = (P1 + P2 - 2 P3)/2 and
// y = sqrt(3)/2 (P1 - P2), and eq. (1)'s u equals sqrt(2) |S|: u is sqrt(2) times the vector sum
// of the pressures and phi its direction. Since sum e_i = 0, a common pressure c added to every
// chamber changes neither, which is the freedom the allocation uses to keep chambers in [0, p_max].
#include "control/pressure.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>

namespace softarm::control {
namespace {

constexpr double kSqrt2 = std::numbers::sqrt2;
constexpr double kSqrt3 = std::numbers::sqrt3;
constexpr std::array<double, kChambers> kChamberAngleRad = {std::numbers::pi / 3.0, -std::numbers::pi / 3.0,
                                                            std::numbers::pi};

// cos(phi - phi_i) for the three chambers: the share of the bending direction each chamber takes.
std::array<double, kChambers> chamber_cosines(double phi_rad) noexcept {
  std::array<double, kChambers> c{};
  for (int i = 0; i < kChambers; ++i) c[i] = std::cos(phi_rad - kChamberAngleRad[i]);
  return c;
}

// With P_i = c + a cos(phi - phi_i): S = a * sum cos(phi - phi_i) e_i = (3/2) a d(phi), because
// sum e_i e_i^T = (3/2) I for three unit vectors 120 deg apart; so u = sqrt(2) (3/2) a.
constexpr double kAmplitudePerU = kSqrt2 / 3.0;

Allocation vented(int saturated) noexcept {
  Allocation a;
  a.saturated = saturated;
  return a;
}

}  // namespace

// eq. (1): u = sqrt((P1-P2)^2 + (P1-P3)^2 + (P3-P2)^2), tan(phi) = sqrt(3)(P1-P2) / (P1+P2-2P3).
PolarInput input_from_pressures(const std::array<double, kChambers>& pressure_kpa) noexcept {
  const double p1 = pressure_kpa[0];
  const double p2 = pressure_kpa[1];
  const double p3 = pressure_kpa[2];
  const double d12 = p1 - p2;
  const double d13 = p1 - p3;
  const double d32 = p3 - p2;
  PolarInput out;
  out.u = std::sqrt(d12 * d12 + d13 * d13 + d32 * d32);
  if (out.u == 0.0) return out;  // no bending plane: report phi = 0 as the header promises
  out.phi_rad = std::atan2(kSqrt3 * d12, p1 + p2 - 2.0 * p3);
  // atan2 gives -pi for a -0 numerator; the header's range is (-pi, pi].
  if (out.phi_rad <= -std::numbers::pi) out.phi_rad = std::numbers::pi;
  return out;
}

// Chamber i carries c + a cos(phi - phi_i) with the lowest at 0, so the highest is
// a (max cos - min cos); requiring it <= p_max bounds u = 3 a / sqrt(2).
double max_input(double phi_rad, double p_max_kpa) noexcept {
  if (!(p_max_kpa > 0.0) || !std::isfinite(phi_rad)) return 0.0;
  const auto c = chamber_cosines(phi_rad);
  const auto [lo, hi] = std::minmax_element(c.begin(), c.end());
  // The spread of three cosines 120 deg apart is in [1.5, sqrt(3)]: never zero.
  return p_max_kpa / (kAmplitudePerU * (*hi - *lo));
}

// Inverse of eq. (1): P_i = c + a cos(phi - phi_i), a = sqrt(2) u / 3, c = -a min_i cos(...).
Allocation allocate(double u, double phi_rad, double p_max_kpa) noexcept {
  // Nothing sensible to realise: vent, and report a clamp so the caller's anti-windup freezes.
  if (std::isnan(u) || !std::isfinite(phi_rad)) return vented(+1);
  if (!(p_max_kpa > 0.0)) return vented(u > 0.0 ? +1 : (u < 0.0 ? -1 : 0));

  Allocation out;
  const double u_max = max_input(phi_rad, p_max_kpa);
  if (u < 0.0) {
    out.saturated = -1;
    u = 0.0;
  } else if (u > u_max) {
    out.saturated = +1;
    u = u_max;
  }
  out.u = u;

  const auto c = chamber_cosines(phi_rad);
  const double amplitude = kAmplitudePerU * u;
  const double lowest = *std::min_element(c.begin(), c.end());
  const double common = -amplitude * lowest;
  for (int i = 0; i < kChambers; ++i) {
    // At u = max_input the top chamber can exceed p_max by an ulp; the clamp keeps the promise.
    out.pressure_kpa[i] = std::clamp(common + amplitude * c[i], 0.0, p_max_kpa);
  }
  return out;
}

}  // namespace softarm::control
