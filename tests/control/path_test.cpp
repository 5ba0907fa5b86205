// Paths (moving setpoints): their values worked out by hand, the sampling used by the
// reachability check, and the check itself on fma-1, whose tip bends at most
// s_max = (L/3)(sin(1.45/3) + sin(2 1.45/3) + sin(1.45)) = 15.2 mm from the axis (L = 20 mm).
#include "control/path.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <stdexcept>

#include "control/presets.hpp"
#include "control/workspace.hpp"
#include "tests/allocation_counter.hpp"

namespace softarm::control {
namespace {

constexpr double kPi = std::numbers::pi;

TEST(Path, SineAboutItsCentre) {
  const Vec3 c(0.005, 0.01, 0.003);
  const Path p = Path::sine(0, 0.003, 10.0, 0.0, c);
  EXPECT_NEAR((p.at(0.0) - c).norm(), 0.0, 1e-15);
  EXPECT_NEAR((p.at(2.5) - Vec3(0.008, 0.01, 0.003)).norm(), 0.0, 1e-15);
  EXPECT_NEAR((p.at(7.5) - Vec3(0.002, 0.01, 0.003)).norm(), 0.0, 1e-15);
  EXPECT_NEAR((p.at(12.5) - p.at(2.5)).norm(), 0.0, 1e-15);  // periodic
  // phase_rad pi/2: a cosine.
  const Path q = Path::sine(2, 0.001, 4.0, kPi / 2, c);
  EXPECT_NEAR(q.at(0.0).z(), 0.004, 1e-15);
  EXPECT_NEAR(q.at(1.0).z(), 0.003, 1e-15);
  EXPECT_DOUBLE_EQ(p.period_s(), 10.0);
  EXPECT_DOUBLE_EQ(p.tracking_start_s(), 10.0);
  EXPECT_EQ(p.moving_axes(), (std::array<bool, 3>{true, false, false}));
}

TEST(Path, CircleInItsPlane) {
  const Vec3 c(0.006, 0.015, 0.0);
  const Path p = Path::circle(0, 2, 0.002, 8.0, 0.0, c);
  EXPECT_NEAR((p.at(0.0) - Vec3(0.008, 0.015, 0.0)).norm(), 0.0, 1e-15);
  EXPECT_NEAR((p.at(2.0) - Vec3(0.006, 0.015, 0.002)).norm(), 0.0, 1e-15);
  EXPECT_NEAR((p.at(4.0) - Vec3(0.004, 0.015, 0.0)).norm(), 0.0, 1e-15);
  for (double t = 0.0; t < 8.0; t += 0.37) EXPECT_NEAR((p.at(t) - c).norm(), 0.002, 1e-15);
  EXPECT_EQ(p.moving_axes(), (std::array<bool, 3>{true, false, true}));
}

TEST(Path, WaypointsLinearAndMinJerk) {
  const std::vector<Waypoint> points{{1.0, Vec3(0, 0, 0)}, {3.0, Vec3(0.004, 0, -0.002)}, {4.0, Vec3(0.004, 0, 0)}};
  const Path lin = Path::waypoints(points, Interpolation::kLinear);
  EXPECT_EQ(lin.at(0.0), Vec3::Zero());       // before the first: the first point
  EXPECT_EQ(lin.at(9.0), Vec3(0.004, 0, 0));  // after the last: the last point
  EXPECT_NEAR((lin.at(1.5) - Vec3(0.001, 0, -0.0005)).norm(), 0.0, 1e-15);
  EXPECT_NEAR((lin.at(3.5) - Vec3(0.004, 0, -0.001)).norm(), 0.0, 1e-15);
  const Path mj = Path::waypoints(points, Interpolation::kMinJerk);
  // s = 1/4 of the first segment: 10/64 - 15/256 + 6/1024 = 0.103515625 of the way.
  EXPECT_NEAR(mj.at(1.5).x(), 0.004 * 0.103515625, 1e-15);
  EXPECT_NEAR(mj.at(2.0).x(), 0.002, 1e-15);  // half-way in time, half-way in space
  EXPECT_NEAR(mj.at(3.0).z(), -0.002, 1e-15);
  // Rest to rest: no speed at a waypoint.
  EXPECT_NEAR((mj.at(3.0 + 1e-4) - mj.at(3.0)).norm() / 1e-4, 0.0, 1e-6);
  EXPECT_DOUBLE_EQ(mj.period_s(), 4.0);
  EXPECT_DOUBLE_EQ(mj.tracking_start_s(), 1.0);
  EXPECT_EQ(mj.moving_axes(), (std::array<bool, 3>{true, false, true}));
}

TEST(Path, BadParametersAreNamed) {
  const Vec3 c = Vec3::Zero();
  const auto message = [](auto make) {
    try {
      make();
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_NE(message([&] { Path::sine(0, -1.0, 1.0, 0.0, c); }).find("amplitude_m"), std::string::npos);
  EXPECT_NE(message([&] { Path::sine(0, 1.0, 0.0, 0.0, c); }).find("period_s"), std::string::npos);
  EXPECT_NE(message([&] { Path::sine(3, 1.0, 1.0, 0.0, c); }).find("axis"), std::string::npos);
  EXPECT_NE(message([&] { Path::sine(0, 1.0, 1.0, NAN, c); }).find("phase_rad"), std::string::npos);
  EXPECT_NE(message([&] { Path::circle(1, 0, 1.0, 1.0, 0.0, c); }).find("plane"), std::string::npos);
  EXPECT_NE(message([&] { Path::circle(0, 1, -1.0, 1.0, 0.0, c); }).find("radius_m"), std::string::npos);
  EXPECT_NE(message([&] { Path::circle(0, 1, 1.0, 1.0, 0.0, Vec3(NAN, 0, 0)); }).find("center_m"), std::string::npos);
  EXPECT_NE(message([&] { Path::waypoints({}, Interpolation::kLinear); }).find("points"), std::string::npos);
  EXPECT_NE(message([&] {
              Path::waypoints({{1.0, c}, {1.0, c}}, Interpolation::kLinear);
            }).find("points[1]"),
            std::string::npos);
  EXPECT_NE(message([&] {
              Path::waypoints({{-1.0, c}}, Interpolation::kLinear);
            }).find("points[0]"),
            std::string::npos);
}

TEST(Path, SamplesAreAtMostTheSpacingApartAndHoldTheExtremes) {
  const double spacing = 1e-4;
  const Path sine = Path::sine(0, 0.003, 10.0, 0.4, Vec3(0.005, 0.0, 0.003));
  const Path circle = Path::circle(0, 2, 0.002, 8.0, 0.0, Vec3(0.006, 0.0, 0.0));
  const Path way = Path::waypoints({{0.5, Vec3(0, 0, 0)}, {2.0, Vec3(0.003, 0, 0.004)}}, Interpolation::kMinJerk);
  for (const Path* p : {&sine, &circle, &way}) {
    const std::vector<PathSample> s = p->samples(spacing);
    ASSERT_GE(s.size(), 2u);
    for (std::size_t i = 1; i < s.size(); ++i) {
      EXPECT_GE(s[i].t_s, s[i - 1].t_s);
      // Along the path, checked on a fine grid between the two samples.
      double along = 0.0;
      for (int k = 0; k < 100; ++k) {
        const double a = s[i - 1].t_s + (s[i].t_s - s[i - 1].t_s) * k / 100.0;
        const double b = s[i - 1].t_s + (s[i].t_s - s[i - 1].t_s) * (k + 1) / 100.0;
        along += (p->at(b) - p->at(a)).norm();
      }
      EXPECT_LE(along, spacing * 1.0001) << to_string(p->kind()) << " at t = " << s[i].t_s;
    }
  }
  // The sine's extremes are sampled exactly, whatever the phase.
  double max_x = -1.0;
  double min_x = 1.0;
  for (const PathSample& s : sine.samples(1e-3)) {
    max_x = std::max(max_x, s.position_m.x());
    min_x = std::min(min_x, s.position_m.x());
  }
  EXPECT_NEAR(max_x, 0.008, 1e-15);
  EXPECT_NEAR(min_x, 0.002, 1e-15);
  EXPECT_EQ(way.samples(spacing).front().t_s, 0.0);
  EXPECT_EQ(way.samples(spacing).back().position_m, Vec3(0.003, 0, 0.004));
}

TEST(Path, SamplesAreCapped) {
  const Path big = Path::sine(0, 1.0, 1.0, 0.0, Vec3::Zero());
  EXPECT_LE(big.samples(1e-6).size(), static_cast<std::size_t>(Path::kMaxPathSamples) + 3);
}

TEST(Path, AtAllocatesNothing) {
  const Path way =
      Path::waypoints({{0.0, Vec3(0, 0, 0)}, {1.0, Vec3(1, 0, 0)}, {2.0, Vec3(1, 1, 0)}}, Interpolation::kMinJerk);
  const Path circle = Path::circle(1, 2, 0.5, 3.0, 0.1, Vec3::Zero());
  const long before = softarm::testing::t_allocations;
  double sum = 0.0;
  for (int i = 0; i < 1000; ++i) sum += way.at(i * 0.003).x() + circle.at(i * 0.003).y();
  EXPECT_EQ(softarm::testing::t_allocations, before);
  EXPECT_TRUE(std::isfinite(sum));
}

TEST(PathReach, TheIssuesSineOnFma1IsReachable) {
  const Preset p = *find_preset("fma-1");
  const Path sine = Path::sine(0, 0.003, 10.0, 0.0, Vec3(0.005, 0.0, 0.003));
  const PathReach r = reach_path(p, sine);
  EXPECT_TRUE(r.reachable) << "t = " << r.t_s << " x = " << r.position_m.x();
  EXPECT_GE(r.samples, 188);  // 2 pi 3 mm / 0.1 mm
}

TEST(PathReach, FirstUnreachablePointAndItsNearest) {
  // x = 5 mm + 12 mm sin(2 pi t / 10) at z = 3 mm leaves the workspace, tolerance included,
  // where sqrt(x^2 + z^2) = s_max + 0.1 mm = 15.304 mm: x = 15.008 mm, sin = 0.834,
  // t = 10 asin(0.834) / (2 pi) = 1.567 s; the first sample beyond it is at most one sample
  // (0.1 mm of path, 13 ms here) later.
  const Preset p = *find_preset("fma-1");
  const Path sine = Path::sine(0, 0.012, 10.0, 0.0, Vec3(0.005, 0.0, 0.003));
  const PathReach r = reach_path(p, sine);
  ASSERT_FALSE(r.reachable);
  EXPECT_GE(r.t_s, 1.567);
  EXPECT_LE(r.t_s, 1.567 + 0.014);
  EXPECT_NEAR((r.position_m - sine.at(r.t_s)).norm(), 0.0, 1e-15);
  EXPECT_GT(r.distance_m, kTargetTolerance_m);
  const Reach nearest = reach(p, r.position_m);
  EXPECT_NEAR((r.nearest_m - nearest.nearest_m).norm(), 0.0, 1e-12);
  // The nearest point is on the boundary: s_max from the axis.
  const double L = p.model.length_m;
  const double s_max = L / 3 * (std::sin(1.45 / 3) + std::sin(2 * 1.45 / 3) + std::sin(1.45));
  EXPECT_NEAR(std::hypot(r.nearest_m.x(), r.nearest_m.z()), s_max, 1e-6);
  // Samples are at most 0.1 mm (here 13 ms) apart, and the one before was within the tolerance.
  const Reach before = reach(p, sine.at(r.t_s - 0.014));  // before the sample ahead of it
  EXPECT_LE(before.distance_m, kTargetTolerance_m);
}

}  // namespace
}  // namespace softarm::control
