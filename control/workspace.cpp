// Reachable workspace by box-constrained least squares: a coarse grid over the joint box picks
// starting points, a projected Levenberg-Marquardt with an active set refines the best of them.
// The problems are tiny (<= 3 variables, <= 3 residuals), so everything is done by hand on
// fixed-size Eigen types.
#include "control/workspace.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

namespace softarm::control {
namespace {

constexpr int kGridPoints = 7;     // per variable, endpoints included: 7^3 = 343 starts at most
constexpr int kRefinedStarts = 6;  // best grid points handed to the local solver
constexpr int kMaxIterations = 60;
constexpr double kDifferenceStep = 1e-7;  // rad, central differences of the residual

using VecN = Eigen::Matrix<double, kMaxChannels, 1>;
using MatN = Eigen::Matrix<double, kMaxChannels, kMaxChannels>;

struct Variable {
  ObserverChannel::Variable kind = ObserverChannel::Variable::kTheta;
  int fma = 0;
  double lo = 0.0;
  double hi = 0.0;
};

// The decision variables and regulated coordinates of a preset, deduplicated (two channels on
// the same variable or coordinate count once).
struct Problem {
  ChainModel chain{};
  JointVars base{};  // values of the variables no channel drives
  std::array<Variable, kMaxChannels> vars{};
  int var_count = 0;
  std::array<int, kMaxChannels> coords{};
  int coord_count = 0;
  double length_total_m = 0.0;
};

Problem make_problem(const Preset& preset) {
  Problem p;
  p.chain = chain_model(preset);
  for (int j = 0; j < kMaxFmas; ++j) {
    p.base.theta_rad[j] = 0.0;
    p.base.phi_rad[j] = p.chain.planar ? 0.0 : preset.fixed_phi_rad[j];
  }
  for (int j = 0; j < p.chain.fmas; ++j) p.length_total_m += p.chain.length_m[j];
  const int count = std::clamp(preset.channel_count, 0, kMaxChannels);
  for (int c = 0; c < count; ++c) {
    const ObserverChannel& ch = preset.channels[c];
    if (ch.fma < 0 || ch.fma >= p.chain.fmas || ch.coordinate < 0 || ch.coordinate > 2) continue;
    const bool var_seen = std::any_of(p.vars.begin(), p.vars.begin() + p.var_count,
                                      [&](const Variable& v) { return v.kind == ch.variable && v.fma == ch.fma; });
    if (!var_seen) {
      Variable v;
      v.kind = ch.variable;
      v.fma = ch.fma;
      const bool theta = ch.variable == ObserverChannel::Variable::kTheta;
      v.lo = theta ? theta_range(preset, ch.fma).first : preset.limits.phi_min_rad;
      v.hi = theta ? theta_range(preset, ch.fma).second : preset.limits.phi_max_rad;
      if (v.hi < v.lo) std::swap(v.lo, v.hi);
      // A phi channel on a planar chain does nothing: pin it so the search does not wander.
      if (!theta && p.chain.planar) v.lo = v.hi = 0.0;
      p.vars[p.var_count++] = v;
    }
    const bool coord_seen = std::find(p.coords.begin(), p.coords.begin() + p.coord_count, ch.coordinate) !=
                            p.coords.begin() + p.coord_count;
    if (!coord_seen) p.coords[p.coord_count++] = ch.coordinate;
  }
  return p;
}

JointVars joints_of(const Problem& p, const VecN& x) {
  JointVars q = p.base;
  for (int i = 0; i < p.var_count; ++i) {
    double& slot =
        p.vars[i].kind == ObserverChannel::Variable::kTheta ? q.theta_rad[p.vars[i].fma] : q.phi_rad[p.vars[i].fma];
    slot = x[i];
  }
  return q;
}

// P (tip(q) - target): only the regulated coordinates; the rest of the vector is zero.
VecN residual(const Problem& p, const VecN& x, const Vec3& target_m) {
  const Vec3 tip = tip_position(p.chain, joints_of(p, x));
  VecN r = VecN::Zero();
  for (int k = 0; k < p.coord_count; ++k) r[k] = tip[p.coords[k]] - target_m[p.coords[k]];
  return r;
}

MatN residual_jacobian(const Problem& p, const VecN& x, const Vec3& target_m) {
  MatN jac = MatN::Zero();
  for (int i = 0; i < p.var_count; ++i) {
    VecN plus = x;
    VecN minus = x;
    plus[i] += kDifferenceStep;
    minus[i] -= kDifferenceStep;
    jac.col(i) = (residual(p, plus, target_m) - residual(p, minus, target_m)) / (2.0 * kDifferenceStep);
  }
  return jac;
}

VecN clamp_to_box(const Problem& p, VecN x) {
  for (int i = 0; i < p.var_count; ++i) x[i] = std::clamp(x[i], p.vars[i].lo, p.vars[i].hi);
  return x;
}

// Projected Levenberg-Marquardt. Variables at a bound whose descent direction points out of the
// box are held there (active set), so a target outside the workspace slides along the boundary
// instead of stalling against it.
VecN refine(const Problem& p, VecN x, const Vec3& target_m, double tolerance_m) {
  double cost = residual(p, x, target_m).squaredNorm();
  double lambda = 1e-3;
  for (int it = 0; it < kMaxIterations && cost > 1e-4 * tolerance_m * tolerance_m; ++it) {
    const VecN r = residual(p, x, target_m);
    const MatN jac = residual_jacobian(p, x, target_m);
    const VecN gradient = jac.transpose() * r;
    std::array<bool, kMaxChannels> free{};
    for (int i = 0; i < p.var_count; ++i) {
      const bool at_lo = x[i] <= p.vars[i].lo && gradient[i] > 0.0;
      const bool at_hi = x[i] >= p.vars[i].hi && gradient[i] < 0.0;
      free[i] = p.vars[i].hi > p.vars[i].lo && !at_lo && !at_hi;
    }
    bool improved = false;
    while (!improved && lambda < 1e12) {
      MatN a = MatN::Identity();
      VecN b = VecN::Zero();
      const MatN jtj = jac.transpose() * jac;
      for (int i = 0; i < p.var_count; ++i) {
        if (!free[i]) continue;
        b[i] = -gradient[i];
        for (int k = 0; k < p.var_count; ++k) {
          if (free[k]) a(i, k) = jtj(i, k);
        }
        // Marquardt's scaling, with a floor for columns that vanish (phi at theta = 0).
        a(i, i) = jtj(i, i) * (1.0 + lambda) + lambda * 1e-12 * p.length_total_m * p.length_total_m;
      }
      const VecN step = a.ldlt().solve(b);
      const VecN candidate = clamp_to_box(p, x + step);
      const double candidate_cost = residual(p, candidate, target_m).squaredNorm();
      if (std::isfinite(candidate_cost) && candidate_cost < cost) {
        const double moved = (candidate - x).norm();
        x = candidate;
        cost = candidate_cost;
        lambda = std::max(lambda * 0.1, 1e-12);
        improved = true;
        if (moved < 1e-14) return x;
      } else {
        lambda *= 10.0;
      }
    }
    if (!improved) break;
  }
  return x;
}

// Every point of an evenly spaced grid over the box, `points` per variable, visited in order.
template <typename Visit>
void for_each_grid_point(const Problem& p, int points, Visit&& visit) {
  std::array<int, kMaxChannels> index{};
  while (true) {
    VecN x = VecN::Zero();
    for (int i = 0; i < p.var_count; ++i) {
      const double f = points > 1 ? static_cast<double>(index[i]) / (points - 1) : 0.0;
      x[i] = p.vars[i].lo + f * (p.vars[i].hi - p.vars[i].lo);
    }
    visit(x);
    int i = 0;
    while (i < p.var_count && ++index[i] == points) index[i++] = 0;
    if (i == p.var_count) return;
  }
}

}  // namespace

Vec3 rest_tip(const Preset& preset) {
  const Problem p = make_problem(preset);
  return tip_position(p.chain, p.base);
}

Reach reach(const Preset& preset, const Vec3& target_m) {
  const Problem p = make_problem(preset);
  Reach out;
  out.joints = p.base;
  if (!target_m.allFinite()) {
    out.nearest_m = tip_position(p.chain, p.base);
    out.distance_m = std::numeric_limits<double>::infinity();
    return out;
  }
  const double tolerance_m = kReachTolerance * std::max(p.length_total_m, 1e-9);

  // Coarse grid: cost of every grid point, then the best few as starts.
  std::vector<std::pair<double, VecN>> starts;
  starts.reserve(343);
  for_each_grid_point(p, kGridPoints,
                      [&](const VecN& x) { starts.emplace_back(residual(p, x, target_m).squaredNorm(), x); });
  const auto refined = std::min<std::size_t>(kRefinedStarts, starts.size());
  std::partial_sort(starts.begin(), starts.begin() + static_cast<std::ptrdiff_t>(refined), starts.end(),
                    [](const auto& a, const auto& b) { return a.first < b.first; });

  VecN best = starts.front().second;
  double best_cost = std::numeric_limits<double>::infinity();
  for (std::size_t s = 0; s < refined; ++s) {
    const VecN x = refine(p, starts[s].second, target_m, tolerance_m);
    const double cost = residual(p, x, target_m).squaredNorm();
    if (cost < best_cost) {
      best_cost = cost;
      best = x;
    }
    if (best_cost < tolerance_m * tolerance_m) break;
  }

  out.joints = joints_of(p, best);
  out.nearest_m = tip_position(p.chain, out.joints);
  out.distance_m = std::sqrt(best_cost);
  out.reachable = out.distance_m < tolerance_m;
  return out;
}

std::pair<double, double> coordinate_range(const Preset& preset, int channel) {
  if (channel < 0 || channel >= std::clamp(preset.channel_count, 0, kMaxChannels)) return {0.0, 0.0};
  return coordinate_ranges(preset)[static_cast<std::size_t>(channel)];
}

std::array<std::pair<double, double>, kMaxChannels> coordinate_ranges(const Preset& preset) {
  std::array<std::pair<double, double>, kMaxChannels> out{};
  const int channels = std::clamp(preset.channel_count, 0, kMaxChannels);
  std::array<int, kMaxChannels> coordinate{};
  for (int c = 0; c < channels; ++c) coordinate[c] = preset.channels[c].coordinate;
  const Problem p = make_problem(preset);
  // ~5000 evaluations whatever the dimension; the grid includes the box corners. One pass for
  // every channel: each tip gives all three coordinates.
  const int points = p.var_count <= 1 ? 401 : (p.var_count == 2 ? 71 : 17);
  std::array<double, 3> lo, hi;
  lo.fill(std::numeric_limits<double>::infinity());
  hi.fill(-std::numeric_limits<double>::infinity());
  for_each_grid_point(p, points, [&](const VecN& x) {
    const Vec3 tip = tip_position(p.chain, joints_of(p, x));
    for (int k = 0; k < 3; ++k) {
      lo[k] = std::min(lo[k], tip[k]);
      hi[k] = std::max(hi[k], tip[k]);
    }
  });
  for (int c = 0; c < channels; ++c)
    if (coordinate[c] >= 0 && coordinate[c] <= 2) out[c] = {lo[coordinate[c]], hi[coordinate[c]]};
  return out;
}

std::vector<Vec3> workspace_samples(const Preset& preset, int max_points) {
  const Problem p = make_problem(preset);
  if (p.var_count == 0) return {tip_position(p.chain, p.base)};
  int points = 2;
  const auto total = [&](int per) {
    double n = 1.0;
    for (int i = 0; i < p.var_count; ++i) n *= per;
    return n;
  };
  while (total(points + 1) <= std::max(max_points, 1)) ++points;
  std::vector<Vec3> out;
  out.reserve(static_cast<std::size_t>(total(points)));
  for_each_grid_point(p, points, [&](const VecN& x) { out.push_back(tip_position(p.chain, joints_of(p, x))); });
  return out;
}

}  // namespace softarm::control
