#include "control/metrics.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace softarm::control {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// Time at which a signal going linearly from a (at ta) to b (at tb) crosses level.
double crossing_time(double ta, double a, double tb, double b, double level) noexcept {
  if (b == a) return tb;
  const double f = std::clamp((level - a) / (b - a), 0.0, 1.0);
  return ta + f * (tb - ta);
}

}  // namespace

std::array<bool, 3> regulated_axes(const Preset& preset) noexcept {
  std::array<bool, 3> out{};
  const int count = std::clamp(preset.channel_count, 0, kMaxChannels);
  for (int c = 0; c < count; ++c) {
    const int k = preset.channels[c].coordinate;
    if (k >= 0 && k < 3) out[k] = true;
  }
  return out;
}

MetricsAccumulator::MetricsAccumulator(std::array<bool, 3> regulated) noexcept : regulated_(regulated) {}

void MetricsAccumulator::start(double t_s, const Vec3& tip_m, const Vec3& target_m) noexcept {
  axis_ = {};
  samples_ = 0;
  effort_u2_s_ = 0.0;
  begin_step(t_s, tip_m, target_m);
}

void MetricsAccumulator::begin_step(double t_s, const Vec3& tip_m, const Vec3& target_m) noexcept {
  target_m_ = target_m;
  for (int k = 0; k < 3; ++k) {
    Axis& a = axis_[k];
    a.start_t_s = t_s;
    a.start_value_m = tip_m[k];
    a.target_m = target_m[k];
    a.step_m = target_m[k] - tip_m[k];
    a.band_m = std::max(kSettlingFraction * std::abs(a.step_m), kSettlingFloor_m);
    a.prev_t_s = t_s;
    a.prev_value_m = tip_m[k];
    a.max_beyond_m = 0.0;
    a.t10_s = kNaN;
    a.t90_s = kNaN;
    a.settled_since_s = std::abs(a.step_m) <= a.band_m ? t_s : kNaN;
  }
}

void MetricsAccumulator::add(double t_s, double dt_s, const Vec3& tip_m, const Vec3& target_m,
                             double effort_u2) noexcept {
  bool changed = false;
  for (int k = 0; k < 3; ++k) {
    if (regulated_[k] && std::abs(target_m[k] - target_m_[k]) > kTargetChange_m) changed = true;
  }
  ++samples_;
  effort_u2_s_ += effort_u2 * dt_s;
  if (changed) begin_step(t_s, tip_m, target_m);  // this sample is the new step's start

  for (int k = 0; k < 3; ++k) {
    Axis& a = axis_[k];
    const double value = tip_m[k];
    const double error = std::abs(target_m[k] - value);
    a.last_error_m = error;
    a.sum_sq_m2 += error * error;
    a.iae_m_s += error * dt_s;
    if (changed) continue;  // step metrics start from this sample

    if (std::abs(a.step_m) >= kTargetChange_m) {
      const double direction = a.step_m > 0.0 ? 1.0 : -1.0;
      a.max_beyond_m = std::max(a.max_beyond_m, (value - a.target_m) * direction);
      // Progress along the step, 0 at the start value, 1 at the target.
      const double prev_progress = (a.prev_value_m - a.start_value_m) / a.step_m;
      const double progress = (value - a.start_value_m) / a.step_m;
      if (std::isnan(a.t10_s) && progress >= 0.1)
        a.t10_s = crossing_time(a.prev_t_s, prev_progress, t_s, progress, 0.1);
      if (std::isnan(a.t90_s) && progress >= 0.9)
        a.t90_s = crossing_time(a.prev_t_s, prev_progress, t_s, progress, 0.9);
    }
    if (error > a.band_m) {
      a.settled_since_s = kNaN;
    } else if (std::isnan(a.settled_since_s)) {
      const double prev_error = std::abs(a.target_m - a.prev_value_m);
      a.settled_since_s = crossing_time(a.prev_t_s, prev_error, t_s, error, a.band_m);
    }
    a.prev_t_s = t_s;
    a.prev_value_m = value;
  }
}

RunMetrics MetricsAccumulator::result() const noexcept {
  RunMetrics out{};
  out.samples = samples_;
  out.effort_u2_s = effort_u2_s_;
  for (int k = 0; k < 3; ++k) {
    AxisMetrics& m = out.axis[k];
    m = AxisMetrics{};
    m.regulated = regulated_[k];
    if (!regulated_[k] || samples_ == 0) continue;
    const Axis& a = axis_[k];
    const bool has_step = std::abs(a.step_m) >= kTargetChange_m;
    m.final_error_m = a.last_error_m;
    m.overshoot_pct = has_step ? 100.0 * std::max(a.max_beyond_m, 0.0) / std::abs(a.step_m) : kNaN;
    m.rise_time_s = has_step ? a.t90_s - a.t10_s : kNaN;  // NaN while 90 % is not reached
    m.settling_time_s = a.settled_since_s - a.start_t_s;  // NaN while unsettled
    m.rmse_m = std::sqrt(a.sum_sq_m2 / static_cast<double>(samples_));
    m.iae_m_s = a.iae_m_s;
  }
  return out;
}

TrackingAccumulator::TrackingAccumulator()
    : history_(kHistory, Vec3::Zero()), sum_sq_(3, std::array<double, kLags>{}) {}

void TrackingAccumulator::clear() noexcept {
  running_ = false;
  started_ = false;
  ticks_ = 0;
  samples_ = 0;
}

void TrackingAccumulator::start(std::array<bool, 3> regulated, std::array<bool, 3> moving, double tick_s,
                                double start_s, double period_s) noexcept {
  regulated_ = regulated;
  moving_ = moving;
  tick_s_ = tick_s > 0.0 ? tick_s : 0.001;
  start_s_ = std::max(start_s, 0.0);
  const double max_lag_ticks = std::min(0.5 * period_s / tick_s_, static_cast<double>(kHistory - 1));
  const int max_ticks = std::isfinite(max_lag_ticks) ? std::max(0, static_cast<int>(max_lag_ticks)) : 0;
  lag_step_ticks_ = std::max(1, (max_ticks + kLags - 2) / (kLags - 1));
  lags_ = std::min(kLags, max_ticks / lag_step_ticks_ + 1);
  for (auto& sums : sum_sq_) sums.fill(0.0);
  max_m_.fill(0.0);
  ticks_ = 0;
  samples_ = 0;
  running_ = true;
  started_ = true;
}

void TrackingAccumulator::add(double path_t_s, const Vec3& tip_m, const Vec3& target_m) noexcept {
  if (!running_) return;
  history_[static_cast<std::size_t>(ticks_ % kHistory)] = target_m;
  const long now = ticks_++;
  // Half a tick early: path_t_s is a sum of periods.
  if (path_t_s < start_s_ - 0.5 * tick_s_) return;
  ++samples_;
  for (int k = 0; k < 3; ++k) {
    if (!regulated_[k]) continue;
    max_m_[k] = std::max(max_m_[k], std::abs(tip_m[k] - target_m[k]));
    std::array<double, kLags>& sums = sum_sq_[static_cast<std::size_t>(k)];
    for (int i = 0; i < lags_; ++i) {
      // Before the path began the target was its first value (ticks before 0 clamp to it).
      const long back = std::max(0L, now - static_cast<long>(i) * lag_step_ticks_);
      const double e = tip_m[k] - history_[static_cast<std::size_t>(back % kHistory)][k];
      sums[static_cast<std::size_t>(i)] += e * e;
    }
  }
}

TrackingMetrics TrackingAccumulator::result() const noexcept {
  TrackingMetrics out{};
  if (!started_ || samples_ == 0) return out;
  out.active = true;
  out.samples = samples_;
  out.start_s = start_s_;
  out.max_lag_s = (lags_ - 1) * lag_step_ticks_ * tick_s_;
  const double n = static_cast<double>(samples_);
  for (int k = 0; k < 3; ++k) {
    if (!regulated_[k]) continue;
    const std::array<double, kLags>& sums = sum_sq_[static_cast<std::size_t>(k)];
    TrackingAxis& a = out.axis[static_cast<std::size_t>(k)];
    a.rms_m = std::sqrt(sums[0] / n);
    a.max_m = max_m_[k];
    if (!moving_[k]) continue;
    int best = 0;
    for (int i = 1; i < lags_; ++i)
      if (sums[static_cast<std::size_t>(i)] < sums[static_cast<std::size_t>(best)]) best = i;
    double offset = 0.0;
    if (best > 0 && best < lags_ - 1) {
      // Vertex of the parabola through the three sums around the minimum.
      const double lo = sums[static_cast<std::size_t>(best - 1)];
      const double mid = sums[static_cast<std::size_t>(best)];
      const double hi = sums[static_cast<std::size_t>(best + 1)];
      const double curvature = lo - 2.0 * mid + hi;
      if (curvature > 0.0) offset = std::clamp(0.5 * (lo - hi) / curvature, -0.5, 0.5);
    }
    a.lag_s = (best + offset) * lag_step_ticks_ * tick_s_;
  }
  return out;
}

}  // namespace softarm::control
