#include "control/stability.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <sstream>
#include <utility>

namespace softarm::control {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

bool positive_finite(double v) { return std::isfinite(v) && v > 0.0; }

Inequality make(std::string id, std::string expression, double lhs, double rhs, double margin, bool gating,
                std::string note) {
  Inequality q;
  q.id = std::move(id);
  q.expression = std::move(expression);
  q.lhs = lhs;
  q.rhs = rhs;
  q.margin = margin;
  q.holds = margin > 0.0;  // false for NaN
  q.gating = gating;
  q.note = std::move(note);
  return q;
}

std::string number(double v) {
  std::ostringstream s;
  s.precision(4);
  s << v;
  return s.str();
}

}  // namespace

StabilityReport stability_report(const Gains& gains, const ModelParams& model, double sigma_min, double sigma_dot_max,
                                 double c1) {
  StabilityReport report;
  const double kp = gains.kp;
  const double km = gains.km;
  const double kv = gains.kv;
  const double alpha = gains.alpha;
  const double ki = gains.ki;
  const double r = model.r;
  const double m_t = model.mass_kg;
  const double sigma = sigma_min;
  const double sigma_dot = std::abs(sigma_dot_max);

  // Proposition 1 needs positive kp, km, kv, alpha, kI and R > 0; sigma > sigma_0 > 0 (Lemma 1).
  {
    const std::array<std::pair<const char*, double>, 7> values = {
        {{"kp", kp}, {"km", km}, {"kv", kv}, {"alpha", alpha}, {"kI", ki}, {"R", r}, {"sigma_min", sigma}}};
    // lhs: the smallest of them (NaN if one is NaN); margin <= 0 as soon as one is bad, even
    // when the bad one is +inf and the smallest is fine.
    double smallest = std::numeric_limits<double>::infinity();
    std::string bad;
    for (const auto& [name, v] : values) {
      if (!positive_finite(v)) bad += bad.empty() ? name : std::string(", ") + name;
      smallest = (std::isnan(v) || std::isnan(smallest)) ? kNaN : std::min(smallest, v);
    }
    const bool all_ok = bad.empty();
    const double margin = all_ok ? smallest : (std::isnan(smallest) ? kNaN : std::min(smallest, 0.0));
    Inequality q = make("positive", "kp, km, kv, alpha, kI, R, sigma_min > 0 and finite", smallest, 0.0, margin, true,
                        all_ok ? "lhs is the smallest of them" : "not positive and finite: " + bad);
    q.holds = all_ok;
    report.inequalities.push_back(std::move(q));
  }

  // eq. (23a): alpha^2 - 4 alpha + 1 + 1/(km R) < 0.
  {
    const double lhs = alpha * alpha - 4.0 * alpha + 1.0 + 1.0 / (km * r);
    std::string note;
    if (km * r > 1.0 / 3.0) {
      note = "holds for alpha in (2 - sqrt(3 - 1/(km R)), 2 + sqrt(3 - 1/(km R)))";
    } else {
      note = "km R = " + number(km * r) + " <= 1/3: fails for every alpha; raise km or R";
    }
    report.inequalities.push_back(
        make("23a", "alpha^2 - 4 alpha + 1 + 1/(km R) < 0", lhs, 0.0, -lhs, true, std::move(note)));
    const double kmr = km * r;
    report.alpha_interval_exists = std::isfinite(kmr) && kmr > 1.0 / 3.0;
    if (report.alpha_interval_exists) {
      const double half_width = std::sqrt(3.0 - 1.0 / kmr);
      report.alpha_min = 2.0 - half_width;
      report.alpha_max = 2.0 + half_width;
    } else {
      report.alpha_min = kNaN;
      report.alpha_max = kNaN;
    }
  }

  // eq. (23b): kI > kp^2/(2 kv sigma^3) + |sigma_dot|/sigma^2, at the worst case sigma = sigma_min.
  {
    const double rhs = kp * kp / (2.0 * kv * sigma * sigma * sigma) + sigma_dot / (sigma * sigma);
    report.inequalities.push_back(make("23b", "kI > kp^2/(2 kv sigma^3) + |sigma_dot|/sigma^2", ki, rhs, ki - rhs, true,
                                       "at sigma = sigma_min = " + number(sigma) +
                                           ", |sigma_dot| <= " + number(sigma_dot) + " 1/s; kI must exceed rhs"));
  }

  // eq. (20a), full form: (R - alpha c1 m_T)(4 alpha - 1 - alpha^2) > km (alpha^2 c1 m_T - 1/km)^2.
  {
    const double lhs = (r - alpha * c1 * m_t) * (4.0 * alpha - 1.0 - alpha * alpha);
    const double inner = alpha * alpha * c1 * m_t - 1.0 / km;
    const double rhs = km * inner * inner;
    report.inequalities.push_back(make(
        "20a", "(R - alpha c1 m_T)(4 alpha - 1 - alpha^2) > km (alpha^2 c1 m_T - 1/km)^2", lhs, rhs, lhs - rhs, false,
        "full form before dropping m_T; needs the unknown constant c1 (here " + number(c1) + ", m_T = " + number(m_t) +
            "), so it is not used for acceptance"));
  }

  // eq. (23c): kv theta_dot^2 > 2 km^2 |delta_dot|^2 (Lambda term neglected) bounds the disturbance
  // rate, not the gains: |delta_dot|^2 / theta_dot^2 < kv / (2 km^2).
  {
    const double r_max = kv / (2.0 * km * km);
    Inequality q = make("23c", "kv theta_dot^2 > 2 km^2 |delta_dot|^2", r_max, 0.0, r_max, false,
                        "a bound on the disturbance: stable while |delta_dot|^2 < " + number(r_max) +
                            " theta_dot^2 (lhs = kv/(2 km^2), neglecting the Lambda term)");
    q.holds = true;
    report.inequalities.push_back(std::move(q));
  }

  report.ok = std::all_of(report.inequalities.begin(), report.inequalities.end(),
                          [](const Inequality& q) { return !q.gating || q.holds; });
  return report;
}

}  // namespace softarm::control
