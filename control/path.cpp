#include "control/path.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <stdexcept>

#include "control/workspace.hpp"

namespace softarm::control {
namespace {

constexpr double kTwoPi = 2.0 * std::numbers::pi;
// Largest speed of a minimum-jerk segment over its mean speed (at s = 1/2: 30/16).
constexpr double kMinJerkPeakSpeed = 1.875;

void require_finite(double value, const char* name) {
  if (!std::isfinite(value)) throw std::invalid_argument(std::string(name) + " must be a finite number");
}

void require_center(const Vec3& center_m) {
  if (!center_m.allFinite()) throw std::invalid_argument("center_m must hold finite numbers");
}

void require_period(double period_s) {
  require_finite(period_s, "period_s");
  if (!(period_s > 0.0)) throw std::invalid_argument("period_s must be > 0");
}

// Fraction of a segment covered at fraction of time s in [0, 1].
double blend(Interpolation interpolation, double s) noexcept {
  if (interpolation == Interpolation::kLinear) return s;
  const double s3 = s * s * s;
  return s3 * (10.0 - 15.0 * s + 6.0 * s * s);
}

int intervals(double length_m, double spacing_m, int minimum) noexcept {
  const double n = std::ceil(length_m / spacing_m);
  if (!(n < 1e7)) return 10000000;
  return std::max(minimum, static_cast<int>(n));
}

}  // namespace

const char* to_string(PathKind kind) noexcept {
  switch (kind) {
    case PathKind::kSine: return "sine";
    case PathKind::kCircle: return "circle";
    case PathKind::kWaypoints: return "waypoints";
  }
  return "sine";
}

const char* to_string(Interpolation interpolation) noexcept {
  return interpolation == Interpolation::kMinJerk ? "min-jerk" : "linear";
}

Path Path::sine(int axis, double amplitude_m, double period_s, double phase_rad, const Vec3& center_m) {
  if (axis < 0 || axis > 2) throw std::invalid_argument("axis must be x, y or z");
  require_finite(amplitude_m, "amplitude_m");
  if (amplitude_m < 0.0) throw std::invalid_argument("amplitude_m must be >= 0");
  require_period(period_s);
  require_finite(phase_rad, "phase_rad");
  require_center(center_m);
  Path p;
  p.kind_ = PathKind::kSine;
  p.axis_a_ = axis;
  p.amplitude_m_ = amplitude_m;
  p.period_s_ = period_s;
  p.phase_rad_ = phase_rad;
  p.center_m_ = center_m;
  return p;
}

Path Path::circle(int axis_a, int axis_b, double radius_m, double period_s, double phase_rad, const Vec3& center_m) {
  if (axis_a < 0 || axis_b > 2 || axis_a >= axis_b) throw std::invalid_argument("plane must be xy, xz or yz");
  require_finite(radius_m, "radius_m");
  if (radius_m < 0.0) throw std::invalid_argument("radius_m must be >= 0");
  require_period(period_s);
  require_finite(phase_rad, "phase_rad");
  require_center(center_m);
  Path p;
  p.kind_ = PathKind::kCircle;
  p.axis_a_ = axis_a;
  p.axis_b_ = axis_b;
  p.amplitude_m_ = radius_m;
  p.period_s_ = period_s;
  p.phase_rad_ = phase_rad;
  p.center_m_ = center_m;
  return p;
}

Path Path::waypoints(std::vector<Waypoint> points, Interpolation interpolation) {
  if (points.empty()) throw std::invalid_argument("points must hold at least one waypoint");
  for (std::size_t i = 0; i < points.size(); ++i) {
    const std::string where = "points[" + std::to_string(i) + "]";
    if (!std::isfinite(points[i].t_s) || !points[i].position_m.allFinite())
      throw std::invalid_argument(where + " must hold finite numbers");
    if (points[i].t_s < 0.0) throw std::invalid_argument(where + ": t_s must be >= 0");
    if (i > 0 && !(points[i].t_s > points[i - 1].t_s))
      throw std::invalid_argument(where + ": t_s must be later than the waypoint before");
  }
  Path p;
  p.kind_ = PathKind::kWaypoints;
  p.points_ = std::move(points);
  p.interpolation_ = interpolation;
  p.center_m_ = p.points_.front().position_m;
  p.period_s_ = p.points_.back().t_s;
  return p;
}

Vec3 Path::at(double t_s) const noexcept {
  switch (kind_) {
    case PathKind::kSine: {
      Vec3 p = center_m_;
      p[axis_a_] += amplitude_m_ * std::sin(kTwoPi * t_s / period_s_ + phase_rad_);
      return p;
    }
    case PathKind::kCircle: {
      const double angle = kTwoPi * t_s / period_s_ + phase_rad_;
      Vec3 p = center_m_;
      p[axis_a_] += amplitude_m_ * std::cos(angle);
      p[axis_b_] += amplitude_m_ * std::sin(angle);
      return p;
    }
    case PathKind::kWaypoints: {
      if (points_.empty()) return center_m_;
      if (!(t_s > points_.front().t_s)) return points_.front().position_m;
      if (t_s >= points_.back().t_s) return points_.back().position_m;
      // First waypoint later than t_s: the segment ends there.
      const auto next =
          std::upper_bound(points_.begin(), points_.end(), t_s, [](double t, const Waypoint& w) { return t < w.t_s; });
      const auto prev = next - 1;
      const double s = (t_s - prev->t_s) / (next->t_s - prev->t_s);
      return prev->position_m + blend(interpolation_, s) * (next->position_m - prev->position_m);
    }
  }
  return center_m_;
}

double Path::period_s() const noexcept { return period_s_; }

double Path::tracking_start_s() const noexcept {
  if (kind_ == PathKind::kWaypoints) return points_.empty() ? 0.0 : points_.front().t_s;
  return period_s_;
}

std::array<bool, 3> Path::moving_axes() const noexcept {
  std::array<bool, 3> moving{};
  switch (kind_) {
    case PathKind::kSine: moving[axis_a_] = amplitude_m_ > 0.0; break;
    case PathKind::kCircle: moving[axis_a_] = moving[axis_b_] = amplitude_m_ > 0.0; break;
    case PathKind::kWaypoints:
      for (const Waypoint& w : points_)
        for (int k = 0; k < 3; ++k) moving[k] = moving[k] || w.position_m[k] != points_.front().position_m[k];
      break;
  }
  return moving;
}

std::vector<PathSample> Path::samples(double spacing_m, int max_samples) const {
  if (!(spacing_m > 0.0)) throw std::invalid_argument("sample spacing must be > 0");
  max_samples = std::max(max_samples, 16);
  std::vector<PathSample> out;
  const auto add = [&](double t_s) { out.push_back({t_s, at(t_s)}); };
  if (kind_ == PathKind::kSine || kind_ == PathKind::kCircle) {
    // Uniform in time; the largest speed is 2 pi A / T for both, so 2 pi A / spacing intervals
    // per period keep consecutive points within spacing along the path.
    const double length_m = kTwoPi * amplitude_m_;
    int n = intervals(length_m, spacing_m, kind_ == PathKind::kSine ? 4 : 8);
    n = std::min(n, max_samples);
    out.reserve(static_cast<std::size_t>(n) + 3);
    for (int i = 0; i <= n; ++i) add(period_s_ * i / n);
    if (kind_ == PathKind::kSine) {
      // The extremes, where a sine leaves the workspace first.
      for (const double quarter : {0.25, 0.75}) {
        const double t = std::fmod(std::fmod((quarter - phase_rad_ / kTwoPi), 1.0) + 1.0, 1.0) * period_s_;
        add(t);
      }
      std::sort(out.begin(), out.end(), [](const PathSample& a, const PathSample& b) { return a.t_s < b.t_s; });
    }
    return out;
  }
  // Waypoints: straight segments in space (minimum-jerk only changes the timing along them).
  const double factor = interpolation_ == Interpolation::kMinJerk ? kMinJerkPeakSpeed : 1.0;
  double total = 0.0;
  for (std::size_t i = 1; i < points_.size(); ++i)
    total += intervals((points_[i].position_m - points_[i - 1].position_m).norm() * factor, spacing_m, 1);
  const double thin = total > max_samples ? total / max_samples : 1.0;
  add(0.0);
  if (points_.front().t_s > 0.0) add(points_.front().t_s);
  for (std::size_t i = 1; i < points_.size(); ++i) {
    const double length_m = (points_[i].position_m - points_[i - 1].position_m).norm() * factor;
    const int n = intervals(length_m, spacing_m * thin, 1);
    const double t0 = points_[i - 1].t_s;
    const double dt = points_[i].t_s - t0;
    for (int k = 1; k <= n; ++k) add(k == n ? points_[i].t_s : t0 + dt * k / n);
  }
  return out;
}

Path Path::with_center(const Vec3& center_m) const {
  Path p = *this;
  if (kind_ == PathKind::kWaypoints) {
    const Vec3 shift = center_m - center_m_;
    for (Waypoint& w : p.points_) w.position_m += shift;
  }
  p.center_m_ = center_m;
  return p;
}

PathReach reach_path(const Preset& preset, const Path& path) {
  PathReach out;
  for (const PathSample& sample : path.samples(kPathCheckSpacing_m)) {
    ++out.samples;
    const Reach r = reach(preset, sample.position_m);
    if (r.reachable || r.distance_m <= kTargetTolerance_m) continue;
    out.reachable = false;
    out.t_s = sample.t_s;
    out.position_m = sample.position_m;
    out.nearest_m = r.nearest_m;
    out.distance_m = r.distance_m;
    return out;
  }
  return out;
}

}  // namespace softarm::control
