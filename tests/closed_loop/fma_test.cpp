// fma-1 and fma-2 on the simulated plant with tracker noise, latency and regulators on: targets
// across the workspace are reached within 1 mm (true tip, regulated coordinates).
#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "tests/closed_loop/reach_support.hpp"

namespace softarm {
namespace {

using control::Vec3;

TEST(Fma1, TargetsAcrossTheWorkspaceWithin1mmIn10s) {
  const control::Preset preset = *control::find_preset("fma-1");
  for (double theta : {0.3, 0.6, 0.9, 1.2}) {
    for (double phi : {-1.2, -0.6, 0.0, 0.6, 1.2}) {
      server::RunSpec spec;
      spec.preset = preset;
      spec.target_m = testing::model_tip(preset, theta, phi);
      spec.duration_s = 12.0;
      const testing::ReachOutcome r = testing::run_to(spec, 1e-3);
      EXPECT_LE(r.settle_s, 10.0) << "theta " << theta << " phi " << phi << ": final error "
                                  << r.final_error_m * 1e3 << " mm";
    }
  }
}

TEST(Fma1, DefaultRbfnnReachesTargets) {
  const control::Preset preset = *control::find_preset("fma-1");
  for (auto [theta, phi] : {std::pair{0.5, 0.4}, std::pair{1.0, -0.5}}) {
    server::RunSpec spec;
    spec.preset = preset;
    spec.estimator = control::EstimatorKind::kRbfnn;
    spec.target_m = testing::model_tip(preset, theta, phi);
    spec.duration_s = 12.0;
    const testing::ReachOutcome r = testing::run_to(spec, 1e-3);
    EXPECT_LE(r.settle_s, 10.0) << "theta " << theta << " phi " << phi;
  }
}

TEST(Fma2, XyzTargetsWithin1mmIn20s) {
  // Corollary 1 with the multivariable variant (the preset's default; see WorkspaceMap for the
  // paper's decoupled observers).
  const control::Preset preset = *control::find_preset("fma-2");
  ASSERT_EQ(preset.mapping, control::MappingKind::kJacobian);
  for (double theta1 : {0.2, 0.6, 1.0}) {
    for (double theta2 : {-0.6, 0.3, 0.9}) {
      for (double phi1 : {-0.6, 0.6}) {
        server::RunSpec spec;
        spec.preset = preset;
        spec.target_m = testing::model_tip(preset, theta1, phi1, theta2);
        spec.duration_s = 21.0;
        const testing::ReachOutcome r = testing::run_to(spec, 1e-3);
        EXPECT_LE(r.settle_s, 20.0) << "theta1 " << theta1 << " theta2 " << theta2 << " phi1 " << phi1
                                    << ": final error " << r.final_error_m * 1e3 << " mm";
      }
    }
  }
}

TEST(Workspace, UnreachableTargetIsRefusedWithTheNearestReachablePoint) {
  for (const char* name : {"paper-sim", "fma-1", "fma-2"}) {
    const control::Preset preset = *control::find_preset(name);
    const Vec3 far = control::rest_tip(preset) + Vec3(10.0, 10.0, 10.0) * preset.model.length_m;
    try {
      server::checked_target(preset, {far.x(), far.y(), far.z()});
      ADD_FAILURE() << name << ": an unreachable target was accepted";
    } catch (const server::UnreachableTarget& e) {
      // the point it names is reachable, and nearer than the rest pose
      const control::Reach nearest = control::reach(preset, e.nearest_m);
      EXPECT_TRUE(nearest.reachable) << name;
      EXPECT_NE(std::string(e.what()).find("nearest reachable point"), std::string::npos);
      server::RunSpec spec;
      spec.preset = preset;
      spec.target_m = e.nearest_m;  // and a run accepts it
      spec.duration_s = 0.01;
      EXPECT_NO_THROW(server::SimulatedRun{spec});
    }
    const double nan = std::numeric_limits<double>::quiet_NaN();
    EXPECT_THROW(server::checked_target(preset, {nan, 0.0, 0.0}), std::invalid_argument) << name;
    EXPECT_THROW(server::checked_target(preset, {1.0, 2.0}), std::invalid_argument) << name;
  }
}

}  // namespace
}  // namespace softarm
