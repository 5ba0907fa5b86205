// Typed parameters of the paper's model, controller, estimators and of the simulated plant.
// Every physical value carries its unit in its name; model values are in the paper's model
// units (u in kPa for the FMA presets). Defaults and sources live in presets.cpp.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <string_view>
#include <utility>

namespace softarm::control {

inline constexpr int kMaxFmas = 2;
inline constexpr int kChambers = 3;

// Controller model of one FMA: the rigid-link model (2) with n virtual joints, G = 1_n.
struct ModelParams {
  int n = 3;       // virtual joints of the controller's rigid-link model
  double k = 5.0;  // joint stiffness in model units: statics theta = n*u/k
  double r = 0.1;  // joint damping R in model units (u per rad/s)
  // kPa per model unit of u. The law runs in the paper's units (bar for the FMA presets, so
  // that its gains and stability conditions keep their meaning); u and delta_hat cross the
  // module boundary in kPa. 1 for paper-sim, whose u is an ideal moment.
  double u_unit_kpa = 1.0;
  double length_m = 1.0;  // FMA length used by the model's kinematics
  double mass_kg = 1.5;   // m_T, for the stability report (20)
};

// Gains of (15)/(24), (11) and (12).
struct Gains {
  double kp = 0.2;     // proportional gain on theta - theta_hat
  double km = 10.0;    // inertia shaping M_d = km*M; scales the damping term kv/km
  double kv = 10.0;    // damping injection
  double alpha = 1.0;  // disturbance estimator rate (11)
  double ki = 5.0;     // integral observer gain (12), per second per normalised length (see Regulator)
};

// The gains by name: the one list the CLI (--gains), the API (PUT /api/gains, /api/config's
// "gain_names"), Foxglove's parameters and the dashboard (through /api/config) all read.
struct GainField {
  std::string_view name;
  double Gains::*member;
};
inline constexpr std::array<GainField, 5> kGainFields{
    {{"kp", &Gains::kp}, {"km", &Gains::km}, {"kv", &Gains::kv}, {"alpha", &Gains::alpha}, {"ki", &Gains::ki}}};

// The field of a canonical gain name ("kp", ..., "ki"), or nullptr.
constexpr const GainField* find_gain(std::string_view name) noexcept {
  for (const GainField& field : kGainFields) {
    if (field.name == name) return &field;
  }
  return nullptr;
}

// A preset's RBFNN sets, by what the API calls them ("default", "paper": control/types.hpp
// to_string). An index into Preset's sets and the Regulator's table of them: the loop thread
// selects a set by this value, never by its name.
enum class RbfnnSet : std::uint8_t { kDefault = 0, kPaper = 1 };
inline constexpr int kRbfnnSets = 2;

// RBFNN estimator of the inverse map coordinate -> joint variable (one per regulated coordinate).
// Plain numbers (trivially copyable): copying a set allocates nothing.
struct RbfnnParams {
  RbfnnSet set = RbfnnSet::kDefault;  // which of the preset's sets these values are
  int neurons = 7;                    // m: Gaussian neurons in the hidden layer (<= kMaxNeurons)
  double centre_lo = 0.0;             // first centre c_1 (input units, see normalise)
  double centre_hi = 0.0;             // last centre c_m; centres are spread evenly in between
  double width = 1.0;                 // rho: Gaussian width (input units)
  int first_batch = 5000;             // b0: pairs before the first fit
  int batch = 100;                    // b: pairs between refits
  int window = 5000;                  // pairs kept for each least-squares fit (sliding window)
  bool normalise = true;              // inputs are mapped to [0, 1] over the coordinate's reachable range
  double ridge = 1e-6;                // Tikhonov regularisation of the least-squares fit
  bool affine = true;                 // add a bias and a linear term to the Gaussian layer
  bool interpolate_only = true;       // use the fit only for targets inside its data's input range
  // rbfnn-joint only (ours): the network starts from a fit of the model's inverse kinematics over
  // the joint box, and the run-time pairs fit a Gaussian correction to it (README "Estimators").
  bool model_prior = false;
  // rbfnn-residual / rbfnn-joint (ours): time constant of the hand-over offset (what (12) wound
  // up before the network took over decays over it instead of jumping away).
  double handover_s = 0.3;
  // rbfnn-residual / rbfnn-joint (ours): the residual integral (12) integrates the error clamped
  // to this fraction of the observer length (a bounded rate: no wind-up over a transient).
  double residual_band = 0.01;
};
inline constexpr int kMaxNeurons = 16;
inline constexpr int kMaxRbfnnWindow = 8192;

// Bounds of the reference prefilter (control/shaping.hpp); both > 0.
struct ShapingLimits {
  double speed_m_s = 0.01;   // |r'| relative to the target's own motion
  double accel_m_s2 = 0.02;  // |r''|
};

// Limits the controller keeps to (anti-windup and allocation).
struct Limits {
  double theta_min_rad = 0.0;   // planar presets allow negative (signed) bending
  double theta_max_rad = 1.45;  // |theta| < pi/2: the prototypes leak beyond it
  double phi_min_rad = -1.3;    // bending-plane range of the regulated phi (z <- phi1)
  double phi_max_rad = 1.3;
  double p_max_kpa = 100.0;  // chamber pressure range [0, p_max]
  double u_max = 1e9;        // |u| bound for plants without chambers (paper-sim)
};

// Which coordinate (0 = x, 1 = y, 2 = z) drives which joint variable, with which sign
// (Corollary 1: x <- theta1, y <- theta2, z <- phi1).
struct ObserverChannel {
  enum class Variable { kTheta, kPhi };
  Variable variable = Variable::kTheta;
  int fma = 0;         // 0-based FMA index
  int coordinate = 0;  // 0 = x, 1 = y, 2 = z
  double sign = 1.0;   // +1 if the coordinate grows with the variable
};
inline constexpr int kMaxChannels = 3;

enum class MappingKind {
  kDecoupled,  // the paper's: one integral observer per channel (12)
  kJacobian,   // multivariable variant: integral action through the model Jacobian
};

// Physical values of one simulated FMA (SI units).
struct FmaPhysics {
  double length_m = 1.0;
  double radius_m = 0.05;  // outer radius: rotational inertia of the links
  double mass_kg = 1.5;
  int links = 3;                       // rigid links of the MuJoCo plant (>= model n)
  double bending_stiffness_nm2 = 0.0;  // EI; joint stiffness = links*EI/length
  double joint_damping_nms = 0.1;      // damping of each plant joint (N m s/rad)
  double moment_per_u_nm = 1.0;        // bending moment per unit u (N m per kPa for FMAs)
  double tip_mass_kg = 0.0;            // tracker coil + cable at the tip
};

struct RegulatorModel {
  bool enabled = false;           // paper-sim applies u as an ideal moment
  double time_constant_s = 0.02;  // first-order lag per chamber
  double slew_kpa_per_s = 3000.0;
  double p_max_kpa = 100.0;
};

struct TrackerModel {
  bool ideal = true;  // every tick, no noise, no latency
  double rate_hz = 40.0;
  double latency_s = 0.015;
  double position_noise_m = 1e-4;   // standard deviation per axis
  double angle_noise_rad = 1.7e-3;  // standard deviation of the orientation error
  unsigned seed = 1;
};

struct PlantParams {
  int fmas = 1;
  bool planar = true;  // paper-sim: bending in the x-y plane only
  bool gravity = false;
  std::array<FmaPhysics, kMaxFmas> fma{};
  RegulatorModel regulator{};
  TrackerModel tracker{};
  double timestep_s = 0.001;  // MuJoCo step; the control period is a multiple of it
};

struct Preset {
  std::string name;
  std::string description;
  int fmas = 1;
  bool planar = true;
  ModelParams model{};  // per FMA, identical for all FMAs of a preset
  Gains gains{};
  RbfnnParams rbfnn_default{};
  RbfnnParams rbfnn_paper{};
  Limits limits{};
  std::array<ObserverChannel, kMaxChannels> channels{};
  int channel_count = 1;
  MappingKind mapping = MappingKind::kDecoupled;
  // Bending plane commanded to FMAs whose phi no observer regulates, in the FMA's own base
  // frame (fma-2: FMA 2 bends in FMA 1's plane).
  std::array<double, kMaxFmas> fixed_phi_rad{};
  double control_period_s = 0.001;
  double theta_dot_cutoff_hz = 0.0;  // low-pass on the differentiated theta; 0 = none
  double actuation_lead_s = 0.0;     // lag from command to moment (regulators), predicted over
  // Length unit of the errors in (12) and of sigma in (23b): the paper's simulation regulates a
  // unit-length arm in metres; 0 = the model's total length (errors as fractions of the arm).
  double observer_length_m = 0.0;
  // A phi observer integrates only while its FMA bends more than this (in its commanded plane).
  double phi_gate_rad = 0.0;
  double sigma_min = 0.3;      // lower bound of sigma in (20)/(23), as the paper states
  double sigma_dot_max = 0.1;  // bound on |d sigma/dt| assumed by the report (1/s)
  // Anti-windup of the estimates (ours; the paper leaves it to future work): the integral
  // observers' clamp to the joint limits and freeze under saturation, and the clamp of RBFNN
  // predictions to the same limits. Off: (12) and the RBFNN as the paper writes them.
  bool anti_windup = true;
  // Reference shaping (ours, issue 11): the estimators regulate to a rate- and
  // acceleration-limited reference that moves to the target, so a step does not whip a light
  // FMA. Off: they regulate to the target itself, as the paper.
  bool shaping = false;
  ShapingLimits shaping_limits{};
  PlantParams plant{};
};

// The preset's set `set` (its rbfnn_default or rbfnn_paper).
inline const RbfnnParams& rbfnn_params(const Preset& preset, RbfnnSet set) noexcept {
  return set == RbfnnSet::kPaper ? preset.rbfnn_paper : preset.rbfnn_default;
}

// theta range of FMA j. An FMA whose bending plane no observer turns (fma-2's distal one)
// bends both ways in its fixed plane: negative theta is the opposite chambers' bend.
inline std::pair<double, double> theta_range(const Preset& preset, int fma) {
  bool phi_regulated = false;
  for (int c = 0; c < preset.channel_count; ++c)
    phi_regulated |= preset.channels[c].variable == ObserverChannel::Variable::kPhi && preset.channels[c].fma == fma;
  if (!preset.planar && !phi_regulated) return {-preset.limits.theta_max_rad, preset.limits.theta_max_rad};
  return {preset.limits.theta_min_rad, preset.limits.theta_max_rad};
}

}  // namespace softarm::control
