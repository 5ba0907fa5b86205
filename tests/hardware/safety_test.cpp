// The safety layer on a scripted plant whose tracker age and failures the test sets tick by tick:
// limits and slew on the way in, hold then fault as frames go stale, latched faults vent until
// reset. The same layer wraps the simulated and the hardware plant in the server (see
// tests/server/control_loop_test.cpp and the hardware-in-the-loop tests for it in use).
#include "hardware/safety.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <vector>

namespace softarm::hardware {
namespace {

constexpr double kDt = 0.001;

// Reports the frame age and statuses the test sets; records every command written.
class ScriptedPlant final : public Plant {
 public:
  double frame_age_s = 0.01;
  PlantStatus read_status = PlantStatus::kOk;
  PlantStatus write_status = PlantStatus::kOk;
  std::vector<control::Command> written;
  int activations = 0;

  void activate() override { ++activations; }
  void deactivate() noexcept override {}
  PlantStatus read(Seconds now, Seconds, control::Measurement& out) noexcept override {
    out.t_s = now.count();
    out.frame_age_s = frame_age_s;
    out.fresh = frame_age_s < 0.03;
    return read_status;
  }
  PlantStatus write(Seconds, Seconds, const control::Command& cmd) noexcept override {
    written.push_back(cmd);
    return write_status;
  }
  std::string name() const override { return "scripted"; }
};

control::Command command(double p1, double p2 = 0.0, double p3 = 0.0) {
  control::Command c;
  c.fmas = 1;
  c.fma[0].pressure_kpa = {p1, p2, p3};
  return c;
}

struct Fixture {
  ScriptedPlant* plant = nullptr;
  std::unique_ptr<SafePlant> safe;
  control::Measurement m;
  double t = 0.0;

  explicit Fixture(SafetyLimits limits = {}) {
    auto p = std::make_unique<ScriptedPlant>();
    plant = p.get();
    safe = std::make_unique<SafePlant>(std::move(p), limits);
    safe->activate();
  }
  // One tick: read, then write cmd; returns the write's status.
  PlantStatus tick(const control::Command& cmd) {
    safe->read(Seconds(t), Seconds(kDt), m);
    const PlantStatus s = safe->write(Seconds(t), Seconds(kDt), cmd);
    t += kDt;
    return s;
  }
  const std::array<double, 3>& last() const { return plant->written.back().fma[0].pressure_kpa; }
};

TEST(Safety, ClampsEachChamberToItsLimit) {
  SafetyLimits limits;
  limits.p_max_kpa[0] = {100.0, 150.0, 200.0};
  limits.slew_kpa_per_s = 1e9;  // no slew limit in this test
  Fixture f(limits);
  f.tick(command(500.0, 500.0, -20.0));
  EXPECT_EQ(f.last()[0], 100.0);
  EXPECT_EQ(f.last()[1], 150.0);
  EXPECT_EQ(f.last()[2], 0.0);
  EXPECT_EQ(f.safe->state(), SafetyState::kOk);
}

TEST(Safety, RisesAreSlewLimitedFallsAreNot) {
  SafetyLimits limits;
  limits.slew_kpa_per_s = 2000.0;  // 2 kPa per 1 ms tick
  Fixture f(limits);
  for (int i = 1; i <= 10; ++i) {
    f.tick(command(100.0));
    EXPECT_NEAR(f.last()[0], 2.0 * i, 1e-9) << i;
  }
  f.tick(command(0.0));  // venting is never delayed
  EXPECT_EQ(f.last()[0], 0.0);
}

TEST(Safety, StaleFramesHoldThePressuresAndMarkTheMeasurement) {
  SafetyLimits limits;
  limits.slew_kpa_per_s = 1e9;
  Fixture f(limits);
  f.tick(command(80.0, 20.0));
  EXPECT_FALSE(f.m.hold);
  f.plant->frame_age_s = 0.15;  // > 100 ms: hold
  f.tick(command(200.0, 10.0));
  EXPECT_TRUE(f.m.hold);
  EXPECT_EQ(f.safe->state(), SafetyState::kHold);
  EXPECT_EQ(f.last()[0], 80.0);  // held: no rise on stale frames
  EXPECT_EQ(f.last()[1], 10.0);  // a fall is always allowed (venting)
  f.plant->frame_age_s = 0.09;   // under 100 ms, but not yet under 80 %: still held
  f.tick(command(60.0));
  EXPECT_EQ(f.safe->state(), SafetyState::kHold);
  f.plant->frame_age_s = 0.02;  // fresh again: commands apply
  f.tick(command(60.0));
  EXPECT_FALSE(f.m.hold);
  EXPECT_EQ(f.safe->state(), SafetyState::kOk);
  EXPECT_EQ(f.last()[0], 60.0);
}

TEST(Safety, AnEstopDuringAHoldVentsAtOnce) {
  SafetyLimits limits;
  limits.slew_kpa_per_s = 1e9;
  Fixture f(limits);
  f.tick(command(80.0, 20.0));
  f.plant->frame_age_s = 0.15;  // hold
  f.tick(command(80.0, 20.0));
  ASSERT_EQ(f.safe->state(), SafetyState::kHold);
  f.tick(command(0.0, 0.0));  // the loop's e-stop: every chamber at 0
  EXPECT_EQ(f.last()[0], 0.0);
  EXPECT_EQ(f.last()[1], 0.0);
  f.tick(command(90.0, 30.0));  // but nothing rises while the frames are stale
  EXPECT_EQ(f.last()[0], 0.0);
}

TEST(Safety, ALostTrackerVentsAndLatchesAFaultUntilReset) {
  SafetyLimits limits;
  limits.slew_kpa_per_s = 1e9;
  Fixture f(limits);
  f.tick(command(80.0));
  f.plant->frame_age_s = 0.6;  // > 500 ms
  EXPECT_EQ(f.tick(command(80.0)), PlantStatus::kFault);
  EXPECT_EQ(f.safe->state(), SafetyState::kFault);
  EXPECT_EQ(f.safe->fault(), FaultCode::kTrackerLost);
  EXPECT_EQ(f.last()[0], 0.0);
  // Latched: fresh frames alone do not clear it; every write vents.
  f.plant->frame_age_s = 0.01;
  EXPECT_EQ(f.tick(command(80.0)), PlantStatus::kFault);
  EXPECT_EQ(f.last()[0], 0.0);
  f.safe->reset_fault();
  EXPECT_EQ(f.tick(command(80.0)), PlantStatus::kOk);
  EXPECT_EQ(f.last()[0], 80.0);
  EXPECT_EQ(f.safe->fault(), FaultCode::kNone);
}

TEST(Safety, AnActuatorErrorVentsAndFaults) {
  Fixture f;
  f.tick(command(1.0));
  f.plant->write_status = PlantStatus::kFault;
  EXPECT_EQ(f.tick(command(1.0)), PlantStatus::kFault);
  EXPECT_EQ(f.safe->fault(), FaultCode::kActuator);
  // latched: every later write vents, whatever is commanded
  EXPECT_EQ(f.tick(command(1.0)), PlantStatus::kFault);
  EXPECT_EQ(f.last()[0], 0.0);
}

TEST(Safety, AFailedReadFaultsAsThePlant) {
  Fixture f;
  f.plant->read_status = PlantStatus::kFault;
  EXPECT_EQ(f.tick(command(10.0)), PlantStatus::kFault);
  EXPECT_EQ(f.safe->fault(), FaultCode::kPlant);
  EXPECT_EQ(f.last()[0], 0.0);
}

TEST(Safety, NonFinitePressureVentsAndFaults) {
  Fixture f;
  f.tick(command(1.0));
  EXPECT_EQ(f.tick(command(std::numeric_limits<double>::quiet_NaN())), PlantStatus::kFault);
  EXPECT_EQ(f.safe->fault(), FaultCode::kNonFinite);
  for (double p : f.last()) EXPECT_EQ(p, 0.0);
}

TEST(Safety, RefusesLimitsThatCannotWork) {
  SafetyLimits bad;
  bad.hold_after_s = 0.6;  // after the fault time
  EXPECT_THROW(SafePlant(std::make_unique<ScriptedPlant>(), bad), std::invalid_argument);
  SafetyLimits negative;
  negative.p_max_kpa[1][2] = -1.0;
  EXPECT_THROW(SafePlant(std::make_unique<ScriptedPlant>(), negative), std::invalid_argument);
  EXPECT_THROW(SafePlant(nullptr, SafetyLimits{}), std::invalid_argument);
}

}  // namespace
}  // namespace softarm::hardware
