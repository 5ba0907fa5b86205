// fma-1 and fma-2 on the simulated plant with tracker noise, latency and regulators on: targets
// across the workspace are reached within 1 mm (true tip, regulated coordinates).
#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "hardware/sim_plant.hpp"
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
      EXPECT_LE(r.settle_s, 10.0) << "theta " << theta << " phi " << phi << ": final error " << r.final_error_m * 1e3
                                  << " mm";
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

// `softarm simulate` runs its plant behind the safety layer serve uses (SafePlant, the preset's
// limits). A run that hits no limit is, sample for sample and bit for bit, what the plant and the
// controller alone give: the reference below is SimulatedRun::step as it was before the layer.
TEST(SimulatedRun, WithinTheSafetyLimitsIsThePlantAndControllerAlone) {
  struct Case {
    const char* preset;
    control::EstimatorKind estimator;
    double theta1, phi1, theta2;
  };
  for (const Case& c : {Case{"paper-sim", control::EstimatorKind::kIntegral, 0.5, 0.0, 0.0},
                        Case{"fma-1", control::EstimatorKind::kIntegral, 0.9, 0.6, 0.0},
                        Case{"fma-1", control::EstimatorKind::kRbfnnResidual, 0.5, -0.7, 0.0},
                        Case{"fma-2", control::EstimatorKind::kIntegral, 0.6, 0.3, 0.4}}) {
    SCOPED_TRACE(std::string(c.preset) + " " + control::to_string(c.estimator));
    const control::Preset preset = *control::find_preset(c.preset);
    server::RunSpec spec;
    spec.preset = preset;
    spec.estimator = c.estimator;
    spec.target_m = testing::model_tip(preset, c.theta1, c.phi1, c.theta2);
    spec.duration_s = 4.0;
    server::SimulatedRun run(spec);

    const hardware::Seconds period(preset.control_period_s);
    hardware::SimPlant plant(preset.plant, period);
    control::Regulator regulator(preset);
    const server::CheckedTarget target =
        server::checked_target(preset, {spec.target_m->x(), spec.target_m->y(), spec.target_m->z()});
    plant.activate();
    control::Measurement m;
    control::Command command;
    plant.read(hardware::Seconds(0.0), period, m);
    regulator.reset(m);
    regulator.set_estimator(c.estimator);
    regulator.set_target(target.target_m, &target.joints);

    control::Sample sample;
    std::int64_t differing = 0;
    std::int64_t limited_ticks = 0;
    for (std::int64_t k = 0; !run.done(); ++k) {
      run.step(sample);
      const hardware::Seconds now(static_cast<double>(k) * preset.control_period_s);
      plant.read(now, period, m);
      m.period_s = preset.control_period_s;
      regulator.update(m, command);
      plant.write(now, period, command);
      bool same = sample.mode == control::Mode::kRunning && sample.tip_m == m.tip[preset.fmas - 1].position_m &&
                  sample.true_tip_m == m.true_tip_m;
      bool limited = false;
      for (int j = 0; j < preset.fmas; ++j) {
        same = same && sample.command[j].u == command.fma[j].u &&
               sample.command[j].pressure_kpa == command.fma[j].pressure_kpa &&
               sample.fma[j].theta_hat_rad == regulator.estimates()[j].theta_hat_rad &&
               sample.fma[j].phi_hat_rad == regulator.estimates()[j].phi_hat_rad;
        limited = limited || run.safety().applied().fma[j].pressure_kpa != command.fma[j].pressure_kpa;
      }
      differing += same ? 0 : 1;
      limited_ticks += limited ? 1 : 0;
    }
    EXPECT_EQ(differing, 0);
    // fma-2's first command (about 9.5 kPa, against gravity) rises faster than the layer's
    // 5 kPa per tick: that tick is slew-limited, with no effect, since the plant's regulator
    // model itself rises only 3 kPa per tick. Nothing else is limited.
    EXPECT_LE(limited_ticks, std::string(c.preset) == "fma-2" ? 1 : 0);
    EXPECT_EQ(run.safety().state(), hardware::SafetyState::kOk);
    EXPECT_GT((sample.true_tip_m - control::rest_tip(preset)).norm(), 1e-3) << "the run moved the arm";
  }
}

// A run whose simulation diverges: the safety layer latches the plant fault, as in serve, and
// the rest of the run is vented and logged as mode fault (before, simulate ran the diverged
// model on, with the controller's commands).
TEST(SimulatedRun, ADivergingPlantIsLatchedAndVentedByTheSafetyLayer) {
  control::Preset preset = *control::find_preset("fma-2");
  // Undamped, the explicit stiffness needs h omega_max < 2: 10 ms is far beyond it.
  for (control::FmaPhysics& fma : preset.plant.fma) fma.joint_damping_nms = 0.0;
  preset.plant.timestep_s = 0.01;
  preset.control_period_s = 0.01;
  server::RunSpec spec;
  spec.preset = preset;
  spec.target_m = testing::model_tip(preset, 0.9, 0.3, 0.6);
  spec.duration_s = 20.0;
  server::SimulatedRun run(spec);
  control::Sample sample;
  std::int64_t first_fault = -1;
  bool vented_after = true;
  while (!run.done()) {
    run.step(sample);
    if (sample.mode == control::Mode::kFault && first_fault < 0) first_fault = sample.seq;
    if (first_fault >= 0 && sample.seq > first_fault)
      for (int j = 0; j < preset.fmas; ++j)
        for (const double p : sample.command[j].pressure_kpa) vented_after = vented_after && p == 0.0;
  }
  ASSERT_GE(first_fault, 0) << "the model did not diverge";
  EXPECT_LT(first_fault, run.ticks() - 1);
  EXPECT_EQ(sample.mode, control::Mode::kFault);
  EXPECT_TRUE(vented_after);
  // SimPlant reports the divergence from its write(), which SafePlant latches as kActuator.
  EXPECT_EQ(run.safety().fault(), hardware::FaultCode::kActuator);
}

}  // namespace
}  // namespace softarm
