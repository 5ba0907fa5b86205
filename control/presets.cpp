// Preset values and where each comes from. "Paper" means Franco et al. 2020 (shared/paper);
// values the paper does not give are chosen here and the reason is written next to them.
#include "control/presets.hpp"

#include <cmath>
#include <numbers>

namespace softarm::control {
namespace {

// --- paper-sim: Sect. 4.1 of the paper -------------------------------------------------------
Preset paper_sim() {
  Preset p;
  p.name = "paper-sim";
  p.description = "the paper's simulation (Sect. 4.1): one FMA, planar, no gravity, ideal sensing";
  p.fmas = 1;
  p.planar = true;
  // Paper: k = 5, R = 0.1, m_T = 1.5, n = 3; L = 1 is implied by x* = 0.5 on a unit-length arm.
  p.model = ModelParams{.n = 3, .k = 5.0, .r = 0.1, .u_unit_kpa = 1.0, .length_m = 1.0, .mass_kg = 1.5};
  // Paper: kp = 0.2, km = 10, kv = 10, alpha = 1, kI = 5.
  p.gains = Gains{.kp = 0.2, .km = 10.0, .kv = 10.0, .alpha = 1.0, .ki = 5.0};
  // Paper: c = 0, rho = 1, b = 100, b0 = 5000, m = 2, on x in metres.
  p.rbfnn_paper = RbfnnParams{.set = RbfnnSet::kPaper,
                              .neurons = 2,
                              .centre_lo = 0.0,
                              .centre_hi = 0.0,
                              .width = 1.0,
                              .first_batch = 5000,
                              .batch = 100,
                              .window = 5000,
                              .normalise = false,
                              .ridge = 1e-9,
                              .affine = false,
                              .interpolate_only = false};
  // Ours: 7 centres spread over the normalised reachable range of x, width = spacing.
  p.rbfnn_default = RbfnnParams{.set = RbfnnSet::kDefault,
                                .neurons = 7,
                                .centre_lo = 0.0,
                                .centre_hi = 1.0,
                                .width = 1.0 / 6.0,
                                .first_batch = 2000,
                                .batch = 100,
                                .window = 4000,
                                .normalise = true,
                                .ridge = 1e-6,
                                .affine = true,
                                .interpolate_only = true,
                                .model_prior = true};
  // Planar: signed theta. |theta| < pi/2 as the paper's prototypes; no chambers, so u is an
  // ideal moment bounded only for safety.
  p.limits = Limits{.theta_min_rad = -1.45,
                    .theta_max_rad = 1.45,
                    .phi_min_rad = 0.0,
                    .phi_max_rad = 0.0,
                    .p_max_kpa = 0.0,
                    .u_max = 100.0};
  p.channels[0] = ObserverChannel{ObserverChannel::Variable::kTheta, 0, 0, 1.0};
  p.channel_count = 1;
  p.control_period_s = 0.001;   // paper-sim row of SPEC §3
  p.theta_dot_cutoff_hz = 0.0;  // ideal sensing: plain difference
  p.sigma_min = 0.3;            // paper: "verify inequalities (23) for all sigma > 0.3"
  p.sigma_dot_max = 0.1;        // ours: the paper gives no bound on d sigma/dt
  // The paper's (12) has no clamp and no freeze (anti-windup is its future work): as written.
  p.anti_windup = false;
  // Reference shaping is ours: off, so the preset runs the paper's equations as written. The
  // bounds, should a user turn it on, are the FMA presets' scaled by the arm's length (1 m
  // against 20 mm).
  p.shaping = false;
  p.shaping_limits = ShapingLimits{.speed_m_s = 0.5, .accel_m_s2 = 2.5};

  PlantParams& plant = p.plant;
  plant.fmas = 1;
  plant.planar = true;
  plant.gravity = false;
  // Plant = the model: 3 uniform links, L = 1, m_T = 1.5, joint stiffness k = 5 (so EI = k L/3),
  // joint damping R = 0.1, u applied as a moment of 1 per unit u on every joint (G = 1_n).
  plant.fma[0] = FmaPhysics{.length_m = 1.0,
                            .radius_m = 0.02,
                            .mass_kg = 1.5,
                            .links = 3,
                            .bending_stiffness_nm2 = 5.0 * 1.0 / 3.0,
                            .joint_damping_nms = 0.1,
                            .moment_per_u_nm = 1.0,
                            .tip_mass_kg = 0.0};
  plant.regulator.enabled = false;
  plant.tracker.ideal = true;
  plant.timestep_s = 0.001;
  return p;
}

// --- fma-1 / fma-2: the paper's experiments (Sect. 4.2) ---------------------------------------
//
// The paper gives m_T = 1.5 g, R = 0.03, n = 3 and the gains; everything else below is ours.
// Geometry: 20 mm long, 10 mm diameter silicone FMA (Ecoflex-like, 1.07 g/cm^3): with three
// 3 mm chambers the solid volume is ~1.15 cm^3, ~1.25 g, plus end caps ~1.5 g: the paper's mass.
// Chambers of radius 1.5 mm centred 3 mm off the axis: one chamber at P gives a moment
// P * A * r = P * 7.07e-6 m^2 * 3e-3 m; eq. (1)'s u is sqrt(2) times the vector sum of the
// pressures, so the moment per unit u is A r / sqrt(2) = 1.5e-5 N m per kPa.
// Units: the paper's experimental gains (kp = 0.2, R = 0.03, ...) only make sense with u in bar,
// the unit of its proportional regulators: in kPa, kp = 0.2 would be a spring 700 times weaker
// than the FMA and R = 0.03 a damping ratio of 0.01. In bar, R = 0.03 bar s/rad is a damping
// ratio of ~0.9 for the FMA below, what a silicone actuator shows. So the model unit of u is the
// bar (u_unit_kpa = 100) and u, delta_hat, pressures still cross every boundary in kPa.
// Stiffness: chosen so that u = 200 kPa bends the FMA by 1.45 rad (83 deg), the largest
// rotation before the prototypes leak (|theta| < pi/2): k = n u / theta = 3 * 2.0 / 1.45 bar/rad.
// Why this stiff and short: (15) cancels the FMA's own spring and leaves the spring n kp; for
// fma-2 the weight of the distal FMA on the proximal one changes with the pose (a gravity
// gradient of up to ~7e-4 N m/rad), which must stay below n kp = 0.6 bar/rad = 9e-4 N m/rad,
// or the proximal FMA drifts faster than (11) can follow (seen with a 30 mm, 9.4e-6 N m/kPa FMA).
constexpr double kFmaLength_m = 0.020;
constexpr double kFmaRadius_m = 0.005;
constexpr double kFmaMass_kg = 1.5e-3;                // paper
constexpr double kMomentPerU_nm = 1.5e-5;             // N m per kPa of u, see above
constexpr double kUnitKpa = 100.0;                    // model unit of u: bar
constexpr double kModelStiffness = 3.0 * 2.0 / 1.45;  // bar/rad, model units (= 4.138)
constexpr double kModelDamping = 0.03;                // paper: R = diag{0.03}, bar s/rad
// EI from the model's statics theta = n u / k and theta = M L / EI with M = c u.
constexpr double kBendingStiffness_nm2 = kMomentPerU_nm * kUnitKpa * kFmaLength_m * kModelStiffness / 3.0;
// Aurora Mini 6DOF sensor (1.8 mm x 9 mm) with the first centimetres of its cable: ~0.2 g.
constexpr double kCoilMass_kg = 0.2e-3;
constexpr int kPlantLinks = 5;  // plant has more links than the model (n = 3)
// The plant's damping is the paper's R: a model joint (q = theta/n) dissipates R c q'^2 per unit,
// i.e. R c theta'^2 / n for the FMA; a plant joint (q = theta/links) with damping d dissipates
// d theta'^2 / links: d = links / n * R * c.
double plant_joint_damping() { return kPlantLinks / 3.0 * kModelDamping * kUnitKpa * kMomentPerU_nm; }

Preset fma_common() {
  Preset p;
  p.planar = false;
  p.model = ModelParams{.n = 3,
                        .k = kModelStiffness,
                        .r = kModelDamping,
                        .u_unit_kpa = kUnitKpa,
                        .length_m = kFmaLength_m,
                        .mass_kg = kFmaMass_kg};
  // Paper Sect. 4.2: kp = 0.2, km = 20, kv = 1, alpha = 1, kI = 10, n = 3.
  p.gains = Gains{.kp = 0.2, .km = 20.0, .kv = 1.0, .alpha = 1.0, .ki = 10.0};
  // Paper Sect. 4.2: c = 0, rho = 1, b0 = 75, b = 75, m = 2 (inputs in metres).
  p.rbfnn_paper = RbfnnParams{.set = RbfnnSet::kPaper,
                              .neurons = 2,
                              .centre_lo = 0.0,
                              .centre_hi = 0.0,
                              .width = 1.0,
                              .first_batch = 75,
                              .batch = 75,
                              .window = 75,
                              .normalise = false,
                              .ridge = 1e-9,
                              .affine = false,
                              .interpolate_only = false};
  // Ours: tracker frames arrive at 40 Hz, so batches count frames: first fit after 2 s.
  p.rbfnn_default = RbfnnParams{.set = RbfnnSet::kDefault,
                                .neurons = 7,
                                .centre_lo = 0.0,
                                .centre_hi = 1.0,
                                .width = 1.0 / 6.0,
                                .first_batch = 80,
                                .batch = 20,
                                .window = 400,
                                .normalise = true,
                                .ridge = 1e-6,
                                .affine = true,
                                .interpolate_only = true,
                                .model_prior = true};
  // Ours, from the small grids of tests/closed_loop/estimators_test: the residual integrates
  // errors up to 2 mm (4 % of the 5 cm observer length) at (12)'s full rate.
  p.rbfnn_default.residual_band = 0.04;
  p.limits = Limits{.theta_min_rad = 0.0,
                    .theta_max_rad = 1.45,
                    .phi_min_rad = -1.3,
                    .phi_max_rad = 1.3,
                    .p_max_kpa = 250.0,
                    .u_max = 1e9};
  p.control_period_s = 0.001;
  p.theta_dot_cutoff_hz = 15.0;  // filtered difference of 40 Hz tracker frames
  p.actuation_lead_s = 0.02;     // the regulators' time constant
  p.observer_length_m = 0.05;    // ours, from the workspace sweep: errors in units of 5 cm
  p.phi_gate_rad = 0.1;          // ours: below 0.1 rad, z barely depends on phi
  p.sigma_min = 0.2;             // paper: "verify inequalities (23) for all sigma > 0.2"
  p.sigma_dot_max = 0.1;
  // Reference shaping (ours, issue 11): 10 mm/s and 50 mm/s^2, chosen among candidates on the
  // issue's fma-2 step (README, "Reference shaping"): a 10 mm step takes ~1.2 s, about the
  // arm's own settling time, and fig4b's sine (1.9 mm/s, 1.2 mm/s^2) passes unchanged.
  p.shaping = false;  // fma_2() turns it on; on fma-1 it does not win (README)
  p.shaping_limits = ShapingLimits{.speed_m_s = 0.01, .accel_m_s2 = 0.05};

  PlantParams& plant = p.plant;
  plant.planar = false;
  plant.gravity = true;
  const FmaPhysics fma{.length_m = kFmaLength_m,
                       .radius_m = kFmaRadius_m,
                       .mass_kg = kFmaMass_kg,
                       .links = kPlantLinks,
                       .bending_stiffness_nm2 = kBendingStiffness_nm2,
                       .joint_damping_nms = plant_joint_damping(),
                       .moment_per_u_nm = kMomentPerU_nm,
                       .tip_mass_kg = kCoilMass_kg};
  plant.fma = {fma, fma};
  // Proportional regulators (Hoerbiger Tecno Basic class): ~20 ms lag, 3 bar/s slew (ours).
  plant.regulator =
      RegulatorModel{.enabled = true, .time_constant_s = 0.02, .slew_kpa_per_s = 3000.0, .p_max_kpa = 250.0};
  // NDI Aurora: 40 Hz (HARDWARE.md); jitter 0.1 mm / 0.1 deg per axis and ~15 ms latency (ours,
  // below NDI's 0.48 mm RMS static accuracy, which is mostly a fixed bias).
  plant.tracker = TrackerModel{.ideal = false,
                               .rate_hz = 40.0,
                               .latency_s = 0.015,
                               .position_noise_m = 1e-4,
                               .angle_noise_rad = 1.7e-3,
                               .seed = 1};
  plant.timestep_s = 0.0002;  // 5 substeps per control tick: the 5-link chain is stiff
  return p;
}

Preset fma_1() {
  Preset p = fma_common();
  p.name = "fma-1";
  p.description = "one FMA, 3-D, gravity, tracker coil on the tip (the paper's first prototype)";
  p.fmas = 1;
  p.plant.fmas = 1;
  // Paper Fig. 4: x and z regulated; x <- theta1, z <- phi1.
  p.channels[0] = ObserverChannel{ObserverChannel::Variable::kTheta, 0, 0, 1.0};
  p.channels[1] = ObserverChannel{ObserverChannel::Variable::kPhi, 0, 2, 1.0};
  p.channel_count = 2;
  return p;
}

Preset fma_2() {
  Preset p = fma_common();
  p.name = "fma-2";
  p.description = "two FMAs in series (Corollary 1): the distal FMA's weight disturbs the first";
  p.fmas = 2;
  p.plant.fmas = 2;
  // Corollary 1: x <- theta1, y <- theta2, z <- phi1. y shrinks as FMA 2 bends: sign -1.
  p.channels[0] = ObserverChannel{ObserverChannel::Variable::kTheta, 0, 0, 1.0};
  p.channels[1] = ObserverChannel{ObserverChannel::Variable::kTheta, 1, 1, -1.0};
  p.channels[2] = ObserverChannel{ObserverChannel::Variable::kPhi, 0, 2, 1.0};
  p.channel_count = 3;
  p.fixed_phi_rad = {0.0, 0.0};  // FMA 2 bends (both ways) in FMA 1's plane
  // The paper's decoupled observers fail on most of this plant's workspace (README, "fma-2
  // workspace map"); the multivariable variant is the default, the paper's stays selectable.
  p.mapping = MappingKind::kJacobian;
  // Gravity turns the proximal FMA's plane down by up to ~0.4 rad: give phi_hat room above the
  // steepest target planes (the decoupled mapping needs cos(phi) > 0, the Jacobian does not).
  p.limits.phi_min_rad = -1.5;
  p.limits.phi_max_rad = 1.5;
  // The whip (an 11 mm step in x: x 139 % beyond, y 9 mm down) is this preset's; shaped,
  // 5 % and 0.25 mm (README, "Reference shaping").
  p.shaping = true;
  return p;
}

}  // namespace

std::optional<Preset> find_preset(std::string_view name) {
  if (name == "paper-sim") return paper_sim();
  if (name == "fma-1") return fma_1();
  if (name == "fma-2") return fma_2();
  return std::nullopt;
}

std::vector<std::string> preset_names() { return {"paper-sim", "fma-1", "fma-2"}; }

}  // namespace softarm::control
