// Metrics of a run per coordinate (SPEC §4, §6), accumulated online in O(1) memory so the
// control loop (or a reader of the logged samples) can feed every tick.
#pragma once

#include <array>
#include <limits>
#include <vector>

#include "control/params.hpp"
#include "control/types.hpp"

namespace softarm::control {

// NaN stands for null (serialised as JSON null): a field that does not apply.
inline constexpr double kMetricNull = std::numeric_limits<double>::quiet_NaN();

struct AxisMetrics {
  // |target - tip| at the last sample.
  double final_error_m = kMetricNull;
  // Largest excursion beyond the target in the step's direction, % of |step|; 0 if none, null
  // without a step (|step| < 1e-9 m).
  double overshoot_pct = kMetricNull;
  // 10 % -> 90 % of the step (interpolated between samples); null without a step or while 90 %
  // has not been reached.
  double rise_time_s = kMetricNull;
  // From the step start until |error| stays within max(2 % |step|, 0.5 mm) (interpolated); null
  // while still outside the band at the last sample.
  double settling_time_s = kMetricNull;
  double rmse_m = kMetricNull;   // over every sample of the run (sample mean)
  double iae_m_s = kMetricNull;  // integral of |error| dt over the run
  bool regulated = false;        // false: every field above is null
};

// How well the tip followed a moving target (a path), per coordinate, after the path's first
// period (Path::tracking_start_s). NaN (null) for a coordinate the preset does not regulate; lag
// also for one the path does not move.
struct TrackingAxis {
  double rms_m = kMetricNull;  // RMS of tip(t) - target(t)
  double max_m = kMetricNull;  // largest |tip(t) - target(t)|
  double lag_s = kMetricNull;  // the delay d in [0, max lag] that minimises RMS(tip(t) - target(t - d))
};

struct TrackingMetrics {
  bool active = false;               // a path ran and its tracking window began
  std::array<TrackingAxis, 3> axis;  // x, y, z
  long samples = 0;                  // ticks in the tracking window
  double start_s = 0.0;              // path time when the window began
  double max_lag_s = 0.0;            // largest lag tried (lags are searched on a grid in [0, it])
};

struct RunMetrics {
  std::array<AxisMetrics, 3> axis;  // x, y, z
  long samples = 0;                 // add() calls since start()
  double effort_u2_s = 0.0;         // integral of the effort (sum of u_j^2) dt
  TrackingMetrics tracking{};       // filled from a TrackingAccumulator when a path ran
};

// Coordinates that a preset's channels regulate.
std::array<bool, 3> regulated_axes(const Preset& preset) noexcept;

// Step metrics refer to the latest step: start() begins one, and any later change of a regulated
// target coordinate by more than 1e-9 m begins a new one (for every axis) at that sample, from the
// tip there. RMSE and IAE cover the whole run. Real-time safe: add() is noexcept, O(1), allocates
// nothing.
class MetricsAccumulator {
 public:
  explicit MetricsAccumulator(std::array<bool, 3> regulated) noexcept;

  // Reference state of the run; not counted as a sample.
  void start(double t_s, const Vec3& tip_m, const Vec3& target_m) noexcept;
  // One sample; dt_s weights the integrals (IAE, effort).
  void add(double t_s, double dt_s, const Vec3& tip_m, const Vec3& target_m, double effort_u2) noexcept;
  RunMetrics result() const noexcept;

  static constexpr double kTargetChange_m = 1e-9;
  static constexpr double kSettlingFraction = 0.02;
  static constexpr double kSettlingFloor_m = 0.5e-3;

 private:
  struct Axis {
    // step
    double start_t_s = 0.0;
    double start_value_m = 0.0;
    double target_m = 0.0;
    double step_m = 0.0;
    double band_m = 0.0;
    double prev_t_s = 0.0;
    double prev_value_m = 0.0;
    double max_beyond_m = 0.0;  // largest (tip - target) * sign(step)
    double t10_s = 0.0;         // NaN until reached
    double t90_s = 0.0;
    double settled_since_s = 0.0;  // NaN while outside the band
    // run
    double last_error_m = 0.0;
    double sum_sq_m2 = 0.0;
    double iae_m_s = 0.0;
  };

  void begin_step(double t_s, const Vec3& tip_m, const Vec3& target_m) noexcept;

  std::array<bool, 3> regulated_;
  std::array<Axis, 3> axis_{};
  Vec3 target_m_ = Vec3::Zero();
  long samples_ = 0;
  double effort_u2_s_ = 0.0;
};

// Tracking figures of a path, incrementally: every tick it stores the target in a fixed ring
// (kHistory ticks) and, for each candidate lag on a grid of kLags values in [0, max lag], adds
// (tip(t) - target(t - lag))^2 to a running sum; the lag is the argmin, refined by a parabola
// through its neighbours. max lag = min(period / 2, (kHistory - 1) ticks). Everything is
// allocated by the constructor: start() and add() are real-time safe (noexcept, no allocation,
// O(kLags) per tick), so the control loop can feed it.
class TrackingAccumulator {
 public:
  static constexpr int kHistory = 8192;  // ticks: 8.2 s at 1 kHz
  static constexpr int kLags = 201;

  TrackingAccumulator();

  // A path begins (path time 0 at the next add()). tick_s: the control period; start_s: when
  // the window begins (Path::tracking_start_s); period_s: the path's period (bounds the lag).
  void start(std::array<bool, 3> regulated, std::array<bool, 3> moving, double tick_s, double start_s,
             double period_s) noexcept;
  void stop() noexcept { running_ = false; }  // the path ended: later add() calls are ignored
  void clear() noexcept;                      // no path: result() is inactive
  // One tick at path time path_t_s (from 0 by tick_s).
  void add(double path_t_s, const Vec3& tip_m, const Vec3& target_m) noexcept;
  TrackingMetrics result() const noexcept;
  bool running() const noexcept { return running_; }

 private:
  std::vector<Vec3> history_;                      // kHistory targets, a ring
  std::vector<std::array<double, kLags>> sum_sq_;  // per axis, per candidate lag
  std::array<double, 3> max_m_{};
  std::array<bool, 3> regulated_{};
  std::array<bool, 3> moving_{};
  long ticks_ = 0;    // add() calls since start()
  long samples_ = 0;  // in the window
  int lag_step_ticks_ = 1;
  int lags_ = 1;  // candidates in use
  double tick_s_ = 0.001;
  double start_s_ = 0.0;
  bool running_ = false;
  bool started_ = false;
};

}  // namespace softarm::control
