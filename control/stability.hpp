// Stability conditions of Proposition 1: the full inequalities (20) and their simplified form
// (23) for m_T << 1, evaluated for given gains and model values. The simplified (23a) and (23b)
// decide acceptance, as the paper uses them for its own gains; the rest is reported for
// information. Not real-time (allocates strings).
#pragma once

#include <string>
#include <vector>

#include "control/params.hpp"

namespace softarm::control {

struct Inequality {
  std::string id;          // "positive", "23a", "23b", "20a", "23c"
  std::string expression;  // the inequality as written, e.g. "alpha^2 - 4 alpha + 1 + 1/(km R) < 0"
  double lhs = 0.0;        // its two sides evaluated (see each entry's note)
  double rhs = 0.0;
  double margin = 0.0;  // oriented so that positive = holds (lhs - rhs or rhs - lhs)
  bool holds = false;   // margin > 0 (false for NaN)
  bool gating = false;  // counts for StabilityReport::ok
  std::string note;     // what the numbers mean, or what to change when it fails
};

struct StabilityReport {
  std::vector<Inequality> inequalities;
  bool alpha_interval_exists = false;  // km R > 1/3: (23a) holds for some alpha
  double alpha_min = 0.0;              // 2 - sqrt(3 - 1/(km R)); NaN when no interval exists
  double alpha_max = 0.0;              // 2 + sqrt(3 - 1/(km R)); NaN when no interval exists
  bool ok = false;                     // every gating inequality holds
};

// sigma_min: lower bound of sigma (x* - x = sigma (theta* - theta)); sigma_dot_max: bound on
// |d sigma / dt| (1/s); c1: the constant of |p| <= c1 m_T |q_dot| used only by the full (20a).
// Gating: all gains, R and sigma_min positive and finite; (23a); (23b) at sigma = sigma_min
// (its right-hand side decreases with sigma, so sigma_min is the worst case).
StabilityReport stability_report(const Gains& gains, const ModelParams& model, double sigma_min, double sigma_dot_max,
                                 double c1 = 1.0);

}  // namespace softarm::control
