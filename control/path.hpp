// Moving setpoints (issue 10, item 1; Fig. 4b of the paper): a target that is a function of time.
// A Path is a value type built (and checked for shape) before the control loop sees it; at() is
// then real-time safe. Time is relative to the path's start: t_s = 0 when the loop applies it.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "control/params.hpp"
#include "control/types.hpp"

namespace softarm::control {

enum class PathKind : std::uint8_t { kSine, kCircle, kWaypoints };
enum class Interpolation : std::uint8_t { kLinear, kMinJerk };

const char* to_string(PathKind kind) noexcept;
const char* to_string(Interpolation interpolation) noexcept;

struct Waypoint {
  double t_s = 0.0;
  Vec3 position_m = Vec3::Zero();
};

// One point of a path, for the reachability check and for drawing it.
struct PathSample {
  double t_s = 0.0;
  Vec3 position_m = Vec3::Zero();
};

class Path {
 public:
  // sine:   center_m + amplitude_m * sin(2 pi t / period_s + phase_rad) along `axis` (0 x, 1 y, 2 z);
  //         with phase 0 it starts at the centre, so a path centred on the current target starts
  //         without a step.
  // circle: center_m + radius_m * (cos(w t + phase) e_a + sin(w t + phase) e_b) in the plane of
  //         axes a < b (xy, xz, yz), w = 2 pi / period_s; it starts at center + radius e_a.
  // Not real-time; throw std::invalid_argument naming the bad parameter (amplitude and radius
  // >= 0, period > 0, everything finite).
  static Path sine(int axis, double amplitude_m, double period_s, double phase_rad, const Vec3& center_m);
  static Path circle(int axis_a, int axis_b, double radius_m, double period_s, double phase_rad, const Vec3& center_m);
  // waypoints: at least one, t_s >= 0 and strictly increasing, finite. Before the first
  // waypoint's time the target is the first point, after the last one the last point. Between
  // two, linear or minimum-jerk (10 s^3 - 15 s^4 + 6 s^5 of the segment's fraction of time s:
  // rest to rest at every waypoint). The points are copied once, here.
  static Path waypoints(std::vector<Waypoint> points, Interpolation interpolation);

  // Real-time safe: noexcept, no allocation, O(log n) for waypoints.
  Vec3 at(double t_s) const noexcept;

  PathKind kind() const noexcept { return kind_; }
  // sine / circle: their period; waypoints: the time of the last waypoint.
  double period_s() const noexcept;
  // When the tracking metrics start (control/metrics.hpp): after the first period of a sine or a
  // circle (the start-up transient excluded); for waypoints at the first waypoint's time.
  double tracking_start_s() const noexcept;
  // Coordinates that move (a sine's axis, a circle's plane; for waypoints those that differ
  // between any two points).
  std::array<bool, 3> moving_axes() const noexcept;

  // Points of the path at most spacing_m apart along it (a bound from the path's largest speed),
  // both ends included: one period for sine / circle (they repeat), from the first to the last
  // waypoint otherwise (plus the first point at t = 0). A sine's extremes are always among them.
  // Not real-time. At most about max_samples points: a denser request is thinned evenly.
  std::vector<PathSample> samples(double spacing_m, int max_samples = kMaxPathSamples) const;

  static constexpr int kMaxPathSamples = 20000;

  // Parameters, for serialising the path back (trial config, state).
  int axis() const noexcept { return axis_a_; }                 // sine
  int axis_a() const noexcept { return axis_a_; }               // circle
  int axis_b() const noexcept { return axis_b_; }               // circle
  double amplitude_m() const noexcept { return amplitude_m_; }  // sine amplitude, circle radius
  double phase_rad() const noexcept { return phase_rad_; }
  const Vec3& center_m() const noexcept { return center_m_; }
  const std::vector<Waypoint>& points() const noexcept { return points_; }
  Interpolation interpolation() const noexcept { return interpolation_; }

  // A copy with another centre; waypoints are all shifted by (center_m - first point).
  Path with_center(const Vec3& center_m) const;

 private:
  PathKind kind_ = PathKind::kSine;
  int axis_a_ = 0;
  int axis_b_ = 1;
  double amplitude_m_ = 0.0;
  double period_s_ = 1.0;
  double phase_rad_ = 0.0;
  Vec3 center_m_ = Vec3::Zero();
  std::vector<Waypoint> points_;
  Interpolation interpolation_ = Interpolation::kLinear;
};

// Spacing along a path of the points checked against the workspace: 0.1 mm, the same as
// kTargetTolerance_m, so that between two accepted points no stretch longer than the tracker's
// accuracy goes unchecked.
inline constexpr double kPathCheckSpacing_m = 1e-4;

// The first point of a path outside the reachable workspace (beyond kTargetTolerance_m).
struct PathReach {
  bool reachable = true;
  double t_s = 0.0;                // time of the first unreachable point (when !reachable)
  Vec3 position_m = Vec3::Zero();  // that point
  Vec3 nearest_m = Vec3::Zero();   // the reachable point nearest to it
  double distance_m = 0.0;         // |position - nearest| over the regulated coordinates
  int samples = 0;                 // points checked
};

// Every point of path.samples(kPathCheckSpacing_m) through reach(), in time order, up to the
// first unreachable one. Not real-time (about a millisecond per point).
PathReach reach_path(const Preset& preset, const Path& path);

}  // namespace softarm::control
