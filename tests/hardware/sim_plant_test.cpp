// The simulated plant against physics: statics theta = M L / EI (= n u / k of the model),
// equilibria under gravity and tip forces checked joint by joint, energy conservation and
// dissipation, the regulator's lag / slew / clamp, the tracker's rate, latency and noise, and
// the stability of MuJoCo's explicit stiffness integration on the fma presets.
#include "hardware/sim_plant.hpp"

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <deque>
#include <new>
#include <numbers>
#include <random>
#include <vector>

#include <Eigen/Geometry>

#include "control/kinematics.hpp"
#include "control/presets.hpp"
#include "control/pressure.hpp"

#include "tests/allocation_counter.hpp"

namespace softarm::hardware {
namespace {

using testing::g_allocations;

using control::Vec3;

control::Preset preset(const char* name) {
  auto p = control::find_preset(name);
  EXPECT_TRUE(p.has_value()) << name;
  return *p;
}

Seconds period_of(const control::Preset& p) { return Seconds(p.control_period_s); }

// A command that realises (u, phi) on every FMA: ideal input, or pressures by the inverse of
// eq. (1) when the plant has regulators.
control::Command command(const control::PlantParams& plant, double u, double phi_rad) {
  control::Command cmd;
  cmd.fmas = plant.fmas;
  for (int j = 0; j < plant.fmas; ++j) {
    cmd.fma[j].u = u;
    cmd.fma[j].phi_rad = phi_rad;
    if (plant.regulator.enabled) {
      cmd.fma[j].pressure_kpa = control::allocate(u, phi_rad, plant.regulator.p_max_kpa).pressure_kpa;
    }
  }
  return cmd;
}

double max_abs_qvel(SimPlant& plant) {
  double v = 0.0;
  for (int i = 0; i < plant.model()->nv; ++i) v = std::max(v, std::abs(plant.data()->qvel[i]));
  return v;
}

// Runs until the joint velocities stay below `still_rad_s` for a second (or max_s passes);
// returns the sim time taken.
double run_to_rest(SimPlant& plant, const control::Command& cmd, Seconds period, double max_s,
                   double still_rad_s = 1e-9) {
  double still_since = -1.0;
  while (plant.time_s() < max_s) {
    EXPECT_EQ(plant.write(Seconds(plant.time_s()), period, cmd), PlantStatus::kOk);
    if (max_abs_qvel(plant) < still_rad_s) {
      if (still_since < 0.0) still_since = plant.time_s();
      if (plant.time_s() - still_since > 1.0) break;
    } else {
      still_since = -1.0;
    }
  }
  return plant.time_s();
}

// Tip axis (frame y) angle from the base y, and its direction in the base x-z plane.
struct Bend {
  double theta = 0.0;
  double phi = 0.0;
};
Bend bend_of(const control::Mat3& relative) {
  const Vec3 axis = relative.col(1);
  return {std::atan2(std::hypot(axis.x(), axis.z()), axis.y()), std::atan2(axis.z(), axis.x())};
}

// Sum over the joints of each hinge pair's bend angle sqrt(qx^2 + qz^2) (planar: signed q).
std::vector<double> joint_bend_sums(SimPlant& plant) {
  const control::PlantParams& params = plant.params();
  const int per = hinges_per_joint(params.planar);
  std::vector<double> sums;
  int dof = 0;
  for (int j = 0; j < params.fmas; ++j) {
    double sum = 0.0;
    for (int i = 0; i < params.fma[j].links; ++i, dof += per) {
      const double* q = plant.data()->qpos + dof;
      sum += per == 1 ? q[0] : std::hypot(q[0], q[1]);
    }
    sums.push_back(sum);
  }
  return sums;
}

// --- statics ------------------------------------------------------------------------------

// The controller model's statics theta = n u / k, with u (kPa at the boundary) in model units.
double model_statics(const control::Preset& p, double u_kpa) {
  return p.model.n * (u_kpa / p.model.u_unit_kpa) / p.model.k;
}

// Paper-sim: u on every joint of k = 5 bends the chain by theta = n u / k (model = plant).
TEST(SimPlantStatics, PaperSimThetaIsNuOverK) {
  const control::Preset p = preset("paper-sim");
  for (const double u : {1.0, -0.8, 2.5}) {
    SimPlant plant(p.plant, period_of(p));
    run_to_rest(plant, command(p.plant, u, 0.0), period_of(p), 600.0);
    const double expected = model_statics(p, u);
    ASSERT_NEAR(expected,
                p.plant.fma[0].moment_per_u_nm * u * p.plant.fma[0].length_m / p.plant.fma[0].bending_stiffness_nm2,
                1e-12);
    EXPECT_NEAR(joint_bend_sums(plant)[0], expected, 1e-4 * std::abs(expected)) << "u = " << u;
    control::Measurement meas;
    ASSERT_EQ(plant.read(Seconds(plant.time_s()), period_of(p), meas), PlantStatus::kOk);
    // Planar: signed rotation about -z, the controller's reading of the pose.
    const Vec3 axis = meas.tip[0].rotation.col(1);
    EXPECT_NEAR(std::atan2(axis.x(), axis.y()), expected, 1e-4 * std::abs(expected)) << "u = " << u;
    EXPECT_NEAR(meas.tip[0].position_m.z(), 0.0, 1e-12);
  }
}

// fma-1 without gravity, ideal input and through regulators + eq. (1): theta = M L / EI and the
// bending plane is the commanded phi. Along a hinge axis (phi = 0, +-pi/2) the universal joints
// bend in a plane and the tip pose is exact; in between they add a small twist per joint
// (two hinges in series are not a rotation about a(phi)), which the looser bound documents.
TEST(SimPlantStatics, FmaThetaIsMLOverEIInPlanePhi) {
  control::Preset p = preset("fma-1");
  p.plant.gravity = false;
  p.plant.tracker.ideal = true;
  for (const bool regulated : {false, true}) {
    p.plant.regulator.enabled = regulated;
    for (const double phi : {0.0, std::numbers::pi / 2.0, -std::numbers::pi / 2.0, 0.7, -1.2}) {
      const double u = 85.0;
      SimPlant plant(p.plant, period_of(p));
      const control::Command cmd = command(p.plant, u, phi);
      run_to_rest(plant, cmd, period_of(p), 20.0, 1e-7);
      const control::FmaPhysics& fma = p.plant.fma[0];
      const double expected = fma.moment_per_u_nm * u * fma.length_m / fma.bending_stiffness_nm2;
      ASSERT_NEAR(expected, model_statics(p, u), 1e-12);
      EXPECT_NEAR(plant.applied_input(0).u, u, 1e-9 * u);
      EXPECT_NEAR(plant.applied_input(0).phi_rad, phi, 1e-9);
      EXPECT_NEAR(joint_bend_sums(plant)[0], expected, 1e-4 * expected) << "phi " << phi;

      control::Measurement meas;
      ASSERT_EQ(plant.read(Seconds(plant.time_s()), period_of(p), meas), PlantStatus::kOk);
      const Bend bend = bend_of(meas.tip[0].rotation);
      const bool on_axis = std::abs(std::sin(2.0 * phi)) < 1e-12;
      const double theta_tol = on_axis ? 1e-4 * expected : 0.02 * expected;
      const double phi_tol = on_axis ? 1e-6 : 0.02;
      EXPECT_NEAR(bend.theta, expected, theta_tol) << "phi " << phi << " regulated " << regulated;
      EXPECT_NEAR(bend.phi, phi, phi_tol) << "phi " << phi << " regulated " << regulated;
      std::printf(
          "[ info ] fma-1 statics regulated=%d phi=%+.3f: theta tip %.6f (expected %.6f, "
          "rel err %.2e), phi tip %+.6f (err %.2e)\n",
          regulated, phi, bend.theta, expected, bend.theta / expected - 1.0, bend.phi, bend.phi - phi);
    }
  }
}

// fma-2 without gravity: each FMA bends by M L / EI relative to its own base, in FMA 1's plane.
TEST(SimPlantStatics, FmaTwoBothSegmentsBend) {
  control::Preset p = preset("fma-2");
  p.plant.gravity = false;
  p.plant.tracker.ideal = true;
  const double u = 60.0;
  SimPlant plant(p.plant, period_of(p));
  run_to_rest(plant, command(p.plant, u, 0.0), period_of(p), 20.0, 1e-7);
  control::Measurement meas;
  ASSERT_EQ(plant.read(Seconds(plant.time_s()), period_of(p), meas), PlantStatus::kOk);
  control::JointVars vars;
  control::bending_from_poses(meas.tip, 2, false, {0.0, 0.0}, vars);
  const double expected = model_statics(p, u);
  for (int j = 0; j < 2; ++j) {
    EXPECT_NEAR(vars.theta_rad[j], expected, 1e-4 * expected) << "fma " << j + 1;
    EXPECT_NEAR(vars.phi_rad[j], 0.0, 1e-9) << "fma " << j + 1;
  }
}

// --- equilibria under external loads ------------------------------------------------------

// Generalised force of a world-frame force f at point p on the hinges between the base and p:
// (p - anchor) x f . axis, by hand from the joint anchors and axes.
double hinge_torque(const mjModel* m, const mjData* d, int joint, const Vec3& point, const Vec3& force) {
  const Vec3 anchor(d->xanchor[3 * joint], d->xanchor[3 * joint + 1], d->xanchor[3 * joint + 2]);
  const Vec3 axis(d->xaxis[3 * joint], d->xaxis[3 * joint + 1], d->xaxis[3 * joint + 2]);
  (void)m;
  return (point - anchor).cross(force).dot(axis);
}

bool is_outboard(const mjModel* m, int body, int joint_body) {
  for (int b = body; b > 0; b = m->body_parentid[b]) {
    if (b == joint_body) return true;
  }
  return false;
}

// At rest, every hinge's spring balances the weight of everything outboard of it.
void expect_gravity_equilibrium(SimPlant& plant, double rel_tol) {
  const mjModel* m = plant.model();
  const mjData* d = plant.data();
  const Vec3 g(m->opt.gravity[0], m->opt.gravity[1], m->opt.gravity[2]);
  for (int joint = 0; joint < m->njnt; ++joint) {
    double gravity_torque = 0.0;
    for (int b = 1; b < m->nbody; ++b) {
      if (!is_outboard(m, b, m->jnt_bodyid[joint])) continue;
      const Vec3 com(d->xipos[3 * b], d->xipos[3 * b + 1], d->xipos[3 * b + 2]);
      gravity_torque += hinge_torque(m, d, joint, com, m->body_mass[b] * g);
    }
    const double spring = m->jnt_stiffness[joint] * d->qpos[m->jnt_qposadr[joint]];
    EXPECT_NEAR(spring, gravity_torque, rel_tol * std::abs(gravity_torque) + 1e-12) << "joint " << joint;
  }
}

TEST(SimPlantPhysics, GravitySagsTheTipAndSettles) {
  const control::Preset p = preset("fma-1");
  SimPlant plant(p.plant, period_of(p));
  const control::Command zero = command(p.plant, 0.0, 0.0);
  const double settled_after = run_to_rest(plant, zero, period_of(p), 10.0, 1e-6);
  EXPECT_LT(settled_after, 5.0) << "the damped chain should settle within seconds";
  EXPECT_LT(max_abs_qvel(plant), 1e-6);
  const Vec3 tip = plant.true_tip();
  EXPECT_LT(tip.z(), -0.01 * p.plant.fma[0].length_m) << "sags under its own and the coil's weight";
  EXPECT_NEAR(tip.x(), 0.0, 1e-12);
  EXPECT_LT(tip.y(), p.plant.fma[0].length_m);
  expect_gravity_equilibrium(plant, 1e-4);
  std::printf("[ info ] fma-1 rest tip under gravity: (%.3e, %.6f, %.6f) m, settled by %.2f s\n", tip.x(), tip.y(),
              tip.z(), settled_after);
}

// A tip force: the chain deflects towards it and every hinge balances its moment.
TEST(SimPlantPhysics, TipForceDeflectsTowardsIt) {
  struct Case {
    const char* preset;
    Vec3 force;
  };
  for (const Case& c : {Case{"paper-sim", Vec3(0.01, 0.0, 0.0)}, Case{"paper-sim", Vec3(2.0, 0.0, 0.0)},
                        Case{"fma-1", Vec3(5e-3, 0.0, 0.0)}, Case{"fma-1", Vec3(2e-3, 0.0, 3e-3)},
                        Case{"fma-2", Vec3(3e-3, 0.0, 0.0)}}) {
    control::Preset p = preset(c.preset);
    p.plant.gravity = false;
    SimPlant plant(p.plant, period_of(p));
    plant.set_tip_force(c.force);
    run_to_rest(plant, command(p.plant, 0.0, 0.0), period_of(p), 600.0, 1e-8);
    const Vec3 tip = plant.true_tip();
    EXPECT_GT(tip.dot(c.force), 0.0) << c.preset;
    EXPECT_GT(tip.x(), 0.0) << c.preset;
    const mjModel* m = plant.model();
    const mjData* d = plant.data();
    for (int joint = 0; joint < m->njnt; ++joint) {
      const double load = hinge_torque(m, d, joint, tip, c.force);
      const double spring = m->jnt_stiffness[joint] * d->qpos[m->jnt_qposadr[joint]];
      EXPECT_NEAR(spring, load, 1e-4 * c.force.norm() * 2.0 * p.plant.fma[0].length_m)
          << c.preset << " joint " << joint;
    }
  }
}

// Kinetic energy 1/2 v^T M v plus the springs' 1/2 K q^2 (no gravity).
double energy(SimPlant& plant) {
  const mjModel* m = plant.model();
  mjData* d = plant.data();
  mj_forward(m, d);
  std::vector<double> full(static_cast<std::size_t>(m->nv * m->nv));
  mj_fullM(m, full.data(), d->qM);
  double kinetic = 0.0;
  for (int a = 0; a < m->nv; ++a) {
    for (int b = 0; b < m->nv; ++b) kinetic += 0.5 * d->qvel[a] * full[a * m->nv + b] * d->qvel[b];
  }
  double elastic = 0.0;
  for (int j = 0; j < m->njnt; ++j) {
    const double q = d->qpos[m->jnt_qposadr[j]];
    elastic += 0.5 * m->jnt_stiffness[j] * q * q;
  }
  return kinetic + elastic;
}

// Free vibration from a bent pose (paper-sim, no input): without damping the energy stays; with
// it, the energy lost equals the work of the joint dampers, integral of sum d qdot^2 dt.
// Asserted in the linear range (0.01 x the pose): at large amplitudes MuJoCo's semi-implicit
// Euler dissipates by itself (the configuration-dependent inertia breaks its symplecticity),
// which the second amplitude measures and prints.
TEST(SimPlantPhysics, EnergyIsConservedOrDissipatedByTheDampers) {
  control::Preset p = preset("paper-sim");
  for (const double scale : {0.01, 1.0}) {
    for (const double damping : {0.0, 0.1}) {
      p.plant.fma[0].joint_damping_nms = damping;
      SimPlant plant(p.plant, period_of(p));
      const double q0[3] = {0.3 * scale, -0.5 * scale, 0.8 * scale};
      for (int i = 0; i < 3; ++i) plant.data()->qpos[i] = q0[i];
      const double e0 = energy(plant);
      const control::Command zero = command(p.plant, 0.0, 0.0);
      double e_min = e0, e_max = e0, damper_work = 0.0;
      double first_second = 0.0, last_second = 0.0;  // mean energies
      for (int k = 0; k < 10000; ++k) {
        double before = 0.0;
        for (int i = 0; i < 3; ++i) before += plant.data()->qvel[i] * plant.data()->qvel[i];
        ASSERT_EQ(plant.write(Seconds(plant.time_s()), period_of(p), zero), PlantStatus::kOk);
        double after = 0.0;
        for (int i = 0; i < 3; ++i) after += plant.data()->qvel[i] * plant.data()->qvel[i];
        damper_work += damping * 0.5 * (before + after) * p.control_period_s;
        const double e = energy(plant);
        e_min = std::min(e_min, e);
        e_max = std::max(e_max, e);
        if (k < 1000) first_second += e / 1000.0;
        if (k >= 9000) last_second += e / 1000.0;
      }
      const double lost = e0 - energy(plant);
      std::printf(
          "[ info ] paper-sim free vibration, amplitude x%.2f, damping %.1f: energy %.4g -> "
          "%.4g over 10 s (min %.4g, max %.4g), dampers' work %.4g\n",
          scale, damping, e0, e0 - lost, e_min, e_max, damper_work);
      if (scale > 0.5) continue;  // numerical dissipation: reported above, not asserted
      if (damping == 0.0) {
        // Semi-implicit Euler conserves a nearby energy: the true one wobbles by O(h omega_max)
        // within a step's oscillation but does not drift.
        EXPECT_LT((e_max - e_min) / e0, 0.1);
        EXPECT_NEAR(last_second, first_second, 0.05 * first_second) << "energy drift without damping";
      } else {
        EXPECT_GT(lost, 0.5 * e0);
        EXPECT_NEAR(lost, damper_work, 0.03 * lost);
      }
    }
  }
}

// --- regulator model ----------------------------------------------------------------------

// Response of slew limiter + first-order lag to a step of size `step` from 0.
double ramp_lag_response(double t, double step, double slew, double tau) {
  const double ramp_end = step / slew;
  if (t <= ramp_end) return slew * (t - tau * (1.0 - std::exp(-t / tau)));
  const double at_end = slew * (ramp_end - tau * (1.0 - std::exp(-ramp_end / tau)));
  return step + (at_end - step) * std::exp(-(t - ramp_end) / tau);
}

TEST(SimPlantRegulator, StepIsSlewLimitedFirstOrderLag) {
  control::Preset p = preset("fma-1");
  p.plant.gravity = false;
  p.plant.tracker.ideal = true;
  const control::RegulatorModel& reg = p.plant.regulator;
  ASSERT_TRUE(reg.enabled);
  for (const double step : {1.0, 100.0}) {
    SimPlant plant(p.plant, period_of(p));
    control::Command cmd;
    cmd.fma[0].pressure_kpa = {step, 0.0, 0.0};
    double previous = 0.0;
    double max_rate = 0.0;
    for (int k = 1; k <= 200; ++k) {
      ASSERT_EQ(plant.write(Seconds(plant.time_s()), period_of(p), cmd), PlantStatus::kOk);
      const double pressure = plant.pressure_kpa(0)[0];
      max_rate = std::max(max_rate, (pressure - previous) / p.control_period_s);
      previous = pressure;
      // Per-step discretisation: the output leads the continuous one by up to one step's slew.
      EXPECT_NEAR(pressure, ramp_lag_response(plant.time_s(), step, reg.slew_kpa_per_s, reg.time_constant_s),
                  reg.slew_kpa_per_s * p.plant.timestep_s + 1e-9)
          << "step " << step << " t " << plant.time_s();
      EXPECT_EQ(plant.pressure_kpa(0)[1], 0.0);
    }
    EXPECT_LE(max_rate, reg.slew_kpa_per_s * (1.0 + 1e-9)) << "step " << step;
    if (step == 1.0) {
      // Small steps are inside the slew limit: a plain first-order lag, 63 % after one tau.
      SimPlant lag(p.plant, period_of(p));
      const int ticks = static_cast<int>(std::round(reg.time_constant_s / p.control_period_s));
      for (int k = 0; k < ticks; ++k) lag.write(Seconds(lag.time_s()), period_of(p), cmd);
      EXPECT_NEAR(lag.pressure_kpa(0)[0], step * (1.0 - std::exp(-1.0)), 0.02 * step);
    }
  }
}

TEST(SimPlantRegulator, ClampsToRangeAndVentsNonsense) {
  control::Preset p = preset("fma-1");
  p.plant.tracker.ideal = true;
  const double p_max = p.plant.regulator.p_max_kpa;
  SimPlant plant(p.plant, period_of(p));
  control::Command cmd;
  cmd.fma[0].pressure_kpa = {4.0 * p_max, -50.0, 0.5 * p_max};
  for (int k = 0; k < 500; ++k) {
    ASSERT_EQ(plant.write(Seconds(plant.time_s()), period_of(p), cmd), PlantStatus::kOk);
    for (const double pressure : plant.pressure_kpa(0)) {
      EXPECT_GE(pressure, 0.0);
      EXPECT_LE(pressure, p_max);
    }
  }
  EXPECT_NEAR(plant.pressure_kpa(0)[0], p_max, 1e-6);
  EXPECT_EQ(plant.pressure_kpa(0)[1], 0.0);
  EXPECT_NEAR(plant.pressure_kpa(0)[2], 0.5 * p_max, 1e-6);
  // The realised input is eq. (1) of the actual pressures, and the read-back reports them.
  const control::PolarInput realised = control::input_from_pressures(plant.pressure_kpa(0));
  EXPECT_DOUBLE_EQ(plant.applied_input(0).u, realised.u);
  control::Measurement meas;
  plant.read(Seconds(plant.time_s()), period_of(p), meas);
  EXPECT_EQ(meas.pressure_kpa[0], plant.pressure_kpa(0));

  cmd.fma[0].pressure_kpa = {std::nan(""), 10.0, 10.0};
  EXPECT_EQ(plant.write(Seconds(plant.time_s()), period_of(p), cmd), PlantStatus::kFault);
  for (int k = 0; k < 500; ++k) plant.write(Seconds(plant.time_s()), period_of(p), cmd);
  EXPECT_NEAR(plant.pressure_kpa(0)[0], 0.0, 1e-6);
  EXPECT_TRUE(plant.data()->qpos[0] == plant.data()->qpos[0]);
}

TEST(SimPlantRegulator, PaperSimHasNoChambers) {
  const control::Preset p = preset("paper-sim");
  SimPlant plant(p.plant, period_of(p));
  control::Command cmd = command(p.plant, 1.0, 0.0);
  cmd.fma[0].pressure_kpa = {50.0, 0.0, 0.0};  // ignored: the input is ideal
  plant.write(Seconds(0.0), period_of(p), cmd);
  control::Measurement meas;
  plant.read(Seconds(plant.time_s()), period_of(p), meas);
  EXPECT_EQ(meas.pressure_kpa[0], (std::array<double, 3>{0.0, 0.0, 0.0}));
  EXPECT_EQ(plant.applied_input(0).u, 1.0);
}

// --- tracker ------------------------------------------------------------------------------

TEST(SimPlantTracker, IdealReturnsTheExactTipEveryRead) {
  const control::Preset p = preset("paper-sim");
  SimPlant plant(p.plant, period_of(p));
  const control::Command cmd = command(p.plant, 1.5, 0.0);
  for (int k = 0; k < 300; ++k) {
    plant.write(Seconds(plant.time_s()), period_of(p), cmd);
    control::Measurement meas;
    ASSERT_EQ(plant.read(Seconds(plant.time_s()), period_of(p), meas), PlantStatus::kOk);
    EXPECT_TRUE(meas.fresh);
    EXPECT_EQ(meas.frame_age_s, 0.0);
    EXPECT_EQ(meas.tip[0].position_m, plant.true_tip());
    EXPECT_EQ(meas.true_tip_m, plant.true_tip());
    EXPECT_TRUE(meas.has_true_tip);
    EXPECT_NEAR(meas.t_s, (k + 1) * p.control_period_s, 1e-9);
  }
}

// Sinusoidal bending, read every control tick: frames at rate_hz, latency_s old, within noise of
// the true pose at their capture time.
TEST(SimPlantTracker, FramesAtRateWithLatency) {
  const control::Preset p = preset("fma-2");
  const control::TrackerModel& tracker = p.plant.tracker;
  ASSERT_FALSE(tracker.ideal);
  SimPlant plant(p.plant, period_of(p));
  const int ticks_per_s = static_cast<int>(std::round(1.0 / p.control_period_s));
  std::vector<std::array<Vec3, 2>> truth;  // per tick, noise-free tips of both FMAs
  truth.push_back({plant.true_pose(0).position_m, plant.true_pose(1).position_m});
  int fresh = 0;
  int fresh_in_second[3] = {0, 0, 0};
  double worst_delayed = 0.0;
  double sum_current = 0.0;
  for (int k = 1; k <= 3 * ticks_per_s; ++k) {
    const double t = plant.time_s();
    const double u = 60.0 + 50.0 * std::sin(2.0 * std::numbers::pi * 2.0 * t);
    const double phi = 0.5 * std::sin(2.0 * std::numbers::pi * 1.0 * t);
    ASSERT_EQ(plant.write(Seconds(t), period_of(p), command(p.plant, u, phi)), PlantStatus::kOk);
    truth.push_back({plant.true_pose(0).position_m, plant.true_pose(1).position_m});
    control::Measurement meas;
    ASSERT_EQ(plant.read(Seconds(plant.time_s()), period_of(p), meas), PlantStatus::kOk);
    EXPECT_GE(meas.frame_age_s, tracker.latency_s - 1e-9);
    EXPECT_LT(meas.frame_age_s, tracker.latency_s + 1.0 / tracker.rate_hz + 1e-9);
    if (!meas.fresh) continue;
    ++fresh;
    ++fresh_in_second[(k - 1) / ticks_per_s];
    // Frames are captured on the control ticks here (25 ms = 25 ticks): compare with the tick.
    // Frames from before t = 0 show the rest pose.
    const int captured = std::max(0, k - static_cast<int>(std::round(meas.frame_age_s / p.control_period_s)));
    for (int j = 0; j < 2; ++j) {
      const double delayed = (meas.tip[j].position_m - truth[captured][j]).norm();
      worst_delayed = std::max(worst_delayed, delayed);
      sum_current += (meas.tip[j].position_m - truth[k][j]).norm();
    }
  }
  for (const int count : fresh_in_second) EXPECT_NEAR(count, tracker.rate_hz, 1.0);
  // 3-D noise of sigma per axis: |e| beyond 6 sigma has probability ~1e-7 per frame.
  EXPECT_LT(worst_delayed, 6.0 * tracker.position_noise_m);
  const double mean_current = sum_current / (2.0 * fresh);
  EXPECT_GT(mean_current, 10.0 * tracker.position_noise_m)
      << "the arm moves millimetres per latency: frames must lag the true tip";
  std::printf(
      "[ info ] tracker: %d fresh frames in 3 s; |measured - true(t - age)| <= %.2e m, "
      "mean |measured - true(t)| = %.2e m\n",
      fresh, worst_delayed, mean_current);
}

TEST(SimPlantTracker, NoiseHasTheConfiguredSpread) {
  const control::Preset p = preset("fma-1");
  const control::TrackerModel& tracker = p.plant.tracker;
  SimPlant plant(p.plant, period_of(p));
  const control::Command zero = command(p.plant, 0.0, 0.0);
  run_to_rest(plant, zero, period_of(p), 10.0, 1e-9);
  const control::Pose truth = plant.true_pose(0);
  double position_sq[3] = {0.0, 0.0, 0.0};
  double angle_sq[3] = {0.0, 0.0, 0.0};
  int frames = 0;
  while (frames < 1000) {
    plant.write(Seconds(plant.time_s()), period_of(p), zero);
    control::Measurement meas;
    plant.read(Seconds(plant.time_s()), period_of(p), meas);
    if (!meas.fresh) continue;
    ++frames;
    const Vec3 dp = meas.tip[0].position_m - truth.position_m;
    const Eigen::AngleAxisd error(meas.tip[0].rotation * truth.rotation.transpose());
    const Vec3 da = error.angle() * error.axis();
    EXPECT_NEAR((meas.tip[0].rotation.transpose() * meas.tip[0].rotation - control::Mat3::Identity()).norm(), 0.0,
                1e-12);
    for (int k = 0; k < 3; ++k) {
      position_sq[k] += dp[k] * dp[k];
      angle_sq[k] += da[k] * da[k];
    }
  }
  for (int k = 0; k < 3; ++k) {
    const double position_std = std::sqrt(position_sq[k] / frames);
    const double angle_std = std::sqrt(angle_sq[k] / frames);
    EXPECT_NEAR(position_std, tracker.position_noise_m, 0.2 * tracker.position_noise_m) << "axis " << k;
    EXPECT_NEAR(angle_std, tracker.angle_noise_rad, 0.2 * tracker.angle_noise_rad) << "axis " << k;
    std::printf("[ info ] tracker noise axis %d: position %.3e m (set %.1e), angle %.3e rad (set %.1e)\n", k,
                position_std, tracker.position_noise_m, angle_std, tracker.angle_noise_rad);
  }
}

TEST(SimPlantTracker, MeasurementAvailableAtStartAndResetRepeats) {
  const control::Preset p = preset("fma-1");
  SimPlant plant(p.plant, period_of(p));
  control::Measurement first;
  ASSERT_EQ(plant.read(Seconds(0.0), period_of(p), first), PlantStatus::kOk);
  EXPECT_TRUE(first.fresh);
  EXPECT_NEAR(first.tip[0].position_m.y(), p.plant.fma[0].length_m, 1e-3);
  control::Measurement again;
  plant.read(Seconds(0.0), period_of(p), again);
  EXPECT_FALSE(again.fresh);

  const control::Command cmd = command(p.plant, 80.0, 0.3);
  std::vector<Vec3> run1;
  for (int k = 0; k < 200; ++k) {
    plant.write(Seconds(plant.time_s()), period_of(p), cmd);
    control::Measurement meas;
    plant.read(Seconds(plant.time_s()), period_of(p), meas);
    run1.push_back(meas.tip[0].position_m);
  }
  plant.set_tip_force(Vec3(1e-3, 0.0, 0.0));
  plant.reset();
  EXPECT_EQ(plant.time_s(), 0.0);
  EXPECT_EQ(plant.pressure_kpa(0), (std::array<double, 3>{0.0, 0.0, 0.0}));
  for (int i = 0; i < plant.nq(); ++i) EXPECT_EQ(plant.data()->qpos[i], 0.0);
  plant.read(Seconds(0.0), period_of(p), first);
  for (int k = 0; k < 200; ++k) {
    plant.write(Seconds(plant.time_s()), period_of(p), cmd);
    control::Measurement meas;
    plant.read(Seconds(plant.time_s()), period_of(p), meas);
    EXPECT_EQ(meas.tip[0].position_m, run1[static_cast<std::size_t>(k)]) << "tick " << k;
  }
}

// --- lifecycle, errors --------------------------------------------------------------------

TEST(SimPlant, ReadWriteResetDoNotAllocate) {
  for (const std::string& name : control::preset_names()) {
    const control::Preset p = preset(name.c_str());
    const long at_construction = g_allocations.load();
    SimPlant plant(p.plant, period_of(p));
    EXPECT_GT(g_allocations.load(), at_construction) << "the counter counts";
    const control::Command cmd = command(p.plant, p.plant.regulator.enabled ? 80.0 : 1.0, 0.4);
    control::Measurement meas;
    const long before = g_allocations.load();
    for (int k = 0; k < 500; ++k) {
      plant.write(Seconds(plant.time_s()), period_of(p), cmd);
      plant.read(Seconds(plant.time_s()), period_of(p), meas);
      if (k == 250) {
        plant.set_tip_force(Vec3(1e-3, 0.0, 0.0));
        plant.reset();
      }
    }
    EXPECT_EQ(g_allocations.load() - before, 0) << name;
  }
}

TEST(SimPlant, RejectsPeriodsThatAreNotStepMultiples) {
  const control::Preset p = preset("fma-1");
  EXPECT_THROW(SimPlant(p.plant, Seconds(0.0)), std::invalid_argument);
  EXPECT_THROW(SimPlant(p.plant, Seconds(0.0003)), std::invalid_argument);
  EXPECT_THROW(SimPlant(p.plant, Seconds(0.0001)), std::invalid_argument);
  SimPlant plant(p.plant, Seconds(0.001));
  EXPECT_EQ(plant.substeps(Seconds(0.001)), 5);
  EXPECT_EQ(plant.substeps(Seconds(0.00104)), 5);
  EXPECT_EQ(plant.substeps(Seconds(0.00001)), 1);
  EXPECT_EQ(plant.substeps(Seconds(0.0)), 5);
  EXPECT_EQ(plant.name(), "sim");
  control::PlantParams slow = p.plant;
  slow.tracker.latency_s = 1.0;
  EXPECT_THROW(SimPlant(slow, Seconds(0.001)), std::invalid_argument);
}

TEST(SimPlant, DivergenceIsLatchedAsFault) {
  control::Preset p = preset("fma-2");
  // Undamped, the explicit stiffness needs h omega_max < 2: 10 ms is far beyond it.
  for (control::FmaPhysics& fma : p.plant.fma) fma.joint_damping_nms = 0.0;
  p.plant.timestep_s = 0.01;
  SimPlant plant(p.plant, Seconds(0.01));
  const control::Command cmd = command(p.plant, 100.0, 0.5);
  PlantStatus status = PlantStatus::kOk;
  for (int k = 0; k < 2000 && status == PlantStatus::kOk; ++k) {
    status = plant.write(Seconds(plant.time_s()), Seconds(0.01), cmd);
  }
  EXPECT_EQ(status, PlantStatus::kFault);
  control::Measurement meas;
  EXPECT_EQ(plant.read(Seconds(0.0), Seconds(0.01), meas), PlantStatus::kFault);
  EXPECT_EQ(plant.write(Seconds(0.0), Seconds(0.01), cmd), PlantStatus::kFault);
  plant.reset();
  EXPECT_EQ(plant.write(Seconds(0.0), Seconds(0.01), command(p.plant, 0.0, 0.0)), PlantStatus::kOk);
}

// MuJoCo's process-wide warning hook runs on the thread that steps (the loop's, in serve): it
// must only record. The warning of a diverging model is counted, its message kept, nothing is
// printed by the stepping thread, and the caller's report prints it once.
TEST(SimPlant, MujocoWarningsAreRecordedNotPrintedAndReportedByTheCaller) {
  control::Preset p = preset("fma-2");
  for (control::FmaPhysics& fma : p.plant.fma) fma.joint_damping_nms = 0.0;  // diverges (above)
  p.plant.timestep_s = 0.01;
  SimPlant plant(p.plant, Seconds(0.01));
  const control::Command cmd = command(p.plant, 100.0, 0.5);
  std::FILE* earlier = std::tmpfile();  // whatever earlier tests left is reported there
  ASSERT_NE(earlier, nullptr);
  report_mujoco_warnings(earlier);
  std::fclose(earlier);
  const std::uint64_t before = mujoco_warnings();
  ::testing::internal::CaptureStderr();
  ::testing::internal::CaptureStdout();
  PlantStatus status = PlantStatus::kOk;
  for (int k = 0; k < 2000 && status == PlantStatus::kOk; ++k)
    status = plant.write(Seconds(plant.time_s()), Seconds(0.01), cmd);
  const std::string printed_out = ::testing::internal::GetCapturedStdout();
  const std::string printed_err = ::testing::internal::GetCapturedStderr();
  ASSERT_EQ(status, PlantStatus::kFault);
  EXPECT_EQ(printed_err, "") << "the hook printed on the stepping thread";
  EXPECT_EQ(printed_out, "");
  EXPECT_GE(mujoco_warnings(), before + 1);
  std::FILE* out = std::tmpfile();
  ASSERT_NE(out, nullptr);
  EXPECT_GE(report_mujoco_warnings(out), 1u);
  EXPECT_EQ(report_mujoco_warnings(out), 0u) << "each warning is reported once";
  std::rewind(out);
  char line[512] = {};
  ASSERT_NE(std::fgets(line, sizeof line, out), nullptr);
  std::fclose(out);
  const std::string report(line);
  EXPECT_EQ(report.rfind("mujoco: ", 0), 0u) << report;
  EXPECT_GT(report.size(), std::string("mujoco: \n").size()) << "the message is kept: " << report;
}

// --- stability of the explicit stiffness integration --------------------------------------

// Random chamber pressures (new set points every 20-200 ms) for `duration_s`; true if the chain
// stays finite, inside |q| < pi, and MuJoCo never flags a divergence.
bool survives_random_inputs(control::PlantParams params, double timestep_s, double duration_s, unsigned seed,
                            bool ideal_input) {
  params.timestep_s = timestep_s;
  params.tracker.ideal = true;
  params.regulator.enabled = !ideal_input;
  SimPlant plant(params, Seconds(timestep_s));
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> pressure(0.0, params.regulator.p_max_kpa);
  std::uniform_real_distribution<double> hold(0.02, 0.2);
  std::uniform_real_distribution<double> u_dist(0.0, 170.0);
  std::uniform_real_distribution<double> phi_dist(-std::numbers::pi, std::numbers::pi);
  control::Command cmd;
  cmd.fmas = params.fmas;
  double next_change = 0.0;
  const Seconds period(1e-3);
  while (plant.time_s() < duration_s) {
    if (plant.time_s() >= next_change) {
      for (int j = 0; j < params.fmas; ++j) {
        for (double& p : cmd.fma[j].pressure_kpa) p = pressure(rng);
        cmd.fma[j].u = u_dist(rng);
        cmd.fma[j].phi_rad = phi_dist(rng);
      }
      next_change = plant.time_s() + hold(rng);
    }
    if (plant.write(Seconds(plant.time_s()), period, cmd) != PlantStatus::kOk) return false;
    for (int i = 0; i < plant.nq(); ++i) {
      const double q = plant.data()->qpos[i];
      if (!std::isfinite(q) || std::abs(q) > std::numbers::pi) return false;
    }
  }
  return true;
}

// The plant with another number of links: the presets spread an FMA's damping over its joints
// in series (each joint carries links x the lumped value), so it scales with the links.
control::PlantParams with_links(control::PlantParams params, int links) {
  for (control::FmaPhysics& fma : params.fma) {
    fma.joint_damping_nms *= static_cast<double>(links) / fma.links;
    fma.links = links;
  }
  return params;
}

TEST(SimPlantStability, FmaTwoSurvivesRandomInputsFor20s) {
  const control::Preset p = preset("fma-2");
  std::vector<double> steps{p.plant.timestep_s};
  if (p.plant.timestep_s != 0.0002) steps.push_back(0.0002);
  for (const control::PlantParams& plant : {p.plant, with_links(p.plant, 6)}) {
    for (const double h : steps) {
      EXPECT_TRUE(survives_random_inputs(plant, h, 20.0, 7, false))
          << plant.fma[0].links << " links, timestep " << h << ", through the regulators";
      EXPECT_TRUE(survives_random_inputs(plant, h, 20.0, 8, true))
          << plant.fma[0].links << " links, timestep " << h << ", ideal input";
    }
  }
}

// Tip trajectory (every millisecond) of the last FMA under a seeded random ideal input.
std::vector<Vec3> random_input_trajectory(control::PlantParams params, double timestep_s, double duration_s,
                                          unsigned seed) {
  params.timestep_s = timestep_s;
  params.tracker.ideal = true;
  params.regulator.enabled = false;
  SimPlant plant(params, Seconds(timestep_s));
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u_dist(0.0, 170.0);
  std::uniform_real_distribution<double> phi_dist(-1.3, 1.3);
  std::uniform_real_distribution<double> hold(0.05, 0.3);
  control::Command cmd;
  cmd.fmas = params.fmas;
  std::vector<Vec3> tips;
  double next_change = 0.0;
  for (int k = 0; k < static_cast<int>(duration_s * 1000.0); ++k) {
    if (k * 1e-3 >= next_change) {
      for (int j = 0; j < params.fmas; ++j) {
        cmd.fma[j].u = u_dist(rng);
        cmd.fma[j].phi_rad = phi_dist(rng);
      }
      next_change = k * 1e-3 + hold(rng);
    }
    while (plant.time_s() < (k + 1) * 1e-3 - 1e-9) {
      if (plant.write(Seconds(plant.time_s()), Seconds(timestep_s), cmd) != PlantStatus::kOk) return {};
    }
    tips.push_back(plant.true_tip());
  }
  return tips;
}

// Not an assertion on the presets: for the lead's budget, which steps survive random inputs and
// how far their tip trajectories are from a 20 us reference.
TEST(SimPlantStability, StepSizeReport) {
  for (const char* name : {"fma-1", "fma-2", "fma-2 6 links"}) {
    const bool six = std::string(name) == "fma-2 6 links";
    control::Preset p = preset(six ? "fma-2" : name);
    if (six) p.plant = with_links(p.plant, 6);
    const std::vector<Vec3> reference = random_input_trajectory(p.plant, 2e-5, 2.0, 21);
    ASSERT_FALSE(reference.empty());
    double largest = 0.0;
    for (const double h : {0.0002, 0.00025, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05}) {
      const bool stable =
          survives_random_inputs(p.plant, h, 5.0, 11, true) && survives_random_inputs(p.plant, h, 5.0, 12, false);
      double worst = 0.0;
      if (stable && h <= 1e-3) {
        const std::vector<Vec3> tips = random_input_trajectory(p.plant, h, 2.0, 21);
        if (tips.size() == reference.size()) {
          for (std::size_t k = 0; k < tips.size(); ++k) worst = std::max(worst, (tips[k] - reference[k]).norm());
        }
      }
      std::printf("[ info ] %s (links %d) timestep %.5f s: %s", name, p.plant.fma[0].links, h,
                  stable ? "stable" : "DIVERGES");
      if (stable && h <= 1e-3) std::printf(", max tip deviation from 20 us steps %.3f mm", worst * 1e3);
      std::printf("\n");
      if (!stable) break;
      largest = h;
    }
    EXPECT_GE(largest, p.plant.timestep_s) << name;
  }
}

}  // namespace
}  // namespace softarm::hardware
