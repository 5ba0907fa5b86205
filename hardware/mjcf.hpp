// The simulated plant's MuJoCo model (SPEC §3), generated from typed parameters: each FMA is
// `links` uniform rigid cylinders in series along their local +y, joined by elastic joints, as
// the rigid-link model (2) of the paper with more links than the controller's n.
//
// Frames (SPEC §2, control/kinematics.hpp): the world frame is the base frame; FMA 1's first link
// starts at the origin pointing along +y; FMA j+1's first link starts at FMA j's tip, in FMA j's
// tip frame. Joints sit at the base of each link:
//   planar: one hinge about local -z (positive bends towards +x);
//   3-D:    a hinge about local +x (positive bends towards +z), then one about local -z
//           (positive bends towards +x): a universal joint, no twist about the link axis.
// Every hinge has stiffness links*EI/L, so a moment M on every joint of an FMA bends it by
// theta = links*M/(links*EI/L) = M L / EI, the continuum beam's end rotation.
//
// Elements (FMA j and link i count from 1, as the paper counts FMAs):
//   bodies fma{j}_link{i}; joints fma{j}_link{i}_z (and fma{j}_link{i}_x in 3-D);
//   site fma{j}_tip at the end of the last link, its frame the tip frame (y = tip axis);
//   body fma{j}_coil, welded at the tip, only if tip_mass_kg > 0: the tracker coil as a point
//   mass (its own child body keeps every link a uniform cylinder; see make_mjcf).
// qpos/qvel order: FMA 1 link 1 .. links, then FMA 2; per link (x, z) in 3-D, (z) planar.
#pragma once

#include <mujoco/mujoco.h>

#include <memory>
#include <string>

#include "control/params.hpp"

namespace softarm::hardware {

struct ModelDeleter {
  void operator()(mjModel* model) const noexcept { mj_deleteModel(model); }
};
struct DataDeleter {
  void operator()(mjData* data) const noexcept { mj_deleteData(data); }
};
using ModelPtr = std::unique_ptr<mjModel, ModelDeleter>;
using DataPtr = std::unique_ptr<mjData, DataDeleter>;

// Hinges per virtual joint: 1 planar, 2 in 3-D.
constexpr int hinges_per_joint(bool planar) noexcept { return planar ? 1 : 2; }

// Radius of the tracker coil's point-ish mass (Aurora Mini 6DOF: 1.8 mm diameter); it only gives
// the coil body a non-zero rotational inertia (solid sphere, 2/5 m r^2).
inline constexpr double kCoilRadius_m = 0.9e-3;

// Element names (fma and link from 1).
std::string link_body_name(int fma, int link);
std::string joint_name(int fma, int link, char axis);  // axis 'x' or 'z'
std::string tip_site_name(int fma);
std::string coil_body_name(int fma);

// Not real-time. MJCF text of the plant. Numbers are written in shortest round-trip form, so
// the compiled model holds exactly the parameters' values. Throws std::invalid_argument for
// parameters no plant can be built from (fmas outside [1, kMaxFmas], non-positive sizes, ...).
std::string make_mjcf(const control::PlantParams& params);

// Not real-time. Compiles MJCF text from memory (mjVFS, no file is written). Throws
// std::runtime_error with MuJoCo's message on failure.
ModelPtr load_mjcf(const std::string& xml);

// Not real-time. load_mjcf(make_mjcf(params)), or a copy (mj_copyModel) of the model an earlier call
// compiled from the same MJCF text (the last 8 texts are kept): the same model, built faster.
ModelPtr make_model(const control::PlantParams& params);

}  // namespace softarm::hardware
