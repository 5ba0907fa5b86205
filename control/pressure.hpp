// Eq. (1): chamber pressures <-> control input u and bending plane phi, and the allocation
// (u, phi) -> (P1, P2, P3) within [0, p_max]. Chambers 1, 2, 3 alone bend towards
// phi = +60 deg, -60 deg, 180 deg (SPEC §2).
#pragma once

#include <array>

#include "control/params.hpp"

namespace softarm::control {

struct PolarInput {
  double u = 0.0;        // sqrt((P1-P2)^2 + (P1-P3)^2 + (P3-P2)^2), kPa
  double phi_rad = 0.0;  // atan2(sqrt(3)(P1-P2), P1+P2-2P3), in (-pi, pi]; 0 when u == 0
};

// eq. (1): u and phi of the given chamber pressures.
PolarInput input_from_pressures(const std::array<double, kChambers>& pressure_kpa) noexcept;

// Largest u that fits in [0, p_max] for bending plane phi (the lowest chamber at 0).
double max_input(double phi_rad, double p_max_kpa) noexcept;

struct Allocation {
  std::array<double, kChambers> pressure_kpa{};
  double u = 0.0;     // the u the pressures realise (== requested inside the limits)
  int saturated = 0;  // +1: u was reduced to max_input, -1: u < 0 was raised to 0
};

// Inverse of eq. (1) with the least common-mode pressure (min chamber = 0): exact inside the
// limits; outside, u is clamped to [0, max_input(phi)] keeping phi, and the clamp reported.
Allocation allocate(double u, double phi_rad, double p_max_kpa) noexcept;

}  // namespace softarm::control
