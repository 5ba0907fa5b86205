// The generated MuJoCo model against hand-derived values: inertias, stiffness, options, the
// frame convention of control/kinematics.hpp, and the paper-sim mass matrix M(q) of a planar
// 3-link chain of uniform rods.
#include "hardware/mjcf.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <numbers>
#include <stdexcept>
#include <vector>

#include "control/kinematics.hpp"
#include "control/presets.hpp"

namespace softarm::hardware {
namespace {

control::PlantParams preset_plant(const char* name) {
  const auto preset = control::find_preset(name);
  EXPECT_TRUE(preset.has_value()) << name;
  return preset->plant;
}

struct Model {
  ModelPtr model;
  DataPtr data;
  explicit Model(const control::PlantParams& params) : model(make_model(params)), data(mj_makeData(model.get())) {}
};

control::Pose site_pose(const mjModel* m, const mjData* d, const std::string& name) {
  const int id = mj_name2id(m, mjOBJ_SITE, name.c_str());
  EXPECT_GE(id, 0) << name;
  control::Pose pose;
  for (int r = 0; r < 3; ++r) {
    pose.position_m[r] = d->site_xpos[3 * id + r];
    for (int c = 0; c < 3; ++c) pose.rotation(r, c) = d->site_xmat[9 * id + 3 * r + c];
  }
  return pose;
}

TEST(Mjcf, EveryPresetCompiles) {
  for (const std::string& name : control::preset_names()) {
    const control::PlantParams params = preset_plant(name.c_str());
    Model model(params);
    int hinges = 0;
    for (int j = 0; j < params.fmas; ++j) hinges += params.fma[j].links * hinges_per_joint(params.planar);
    EXPECT_EQ(model.model->nq, hinges) << name;
    EXPECT_EQ(model.model->nv, hinges) << name;
    EXPECT_DOUBLE_EQ(model.model->opt.timestep, params.timestep_s) << name;
    EXPECT_EQ(model.model->opt.integrator, mjINT_EULER) << name;
    EXPECT_TRUE(model.model->opt.disableflags & mjDSBL_CONTACT) << name;
    EXPECT_DOUBLE_EQ(model.model->opt.gravity[2], params.gravity ? -9.81 : 0.0) << name;
    for (int j = 1; j <= params.fmas; ++j) {
      EXPECT_GE(mj_name2id(model.model.get(), mjOBJ_SITE, tip_site_name(j).c_str()), 0);
      EXPECT_EQ(mj_name2id(model.model.get(), mjOBJ_BODY, coil_body_name(j).c_str()) >= 0,
                params.fma[j - 1].tip_mass_kg > 0.0);
    }
  }
}

// Masses, inertias, stiffness and damping are the parameters' values, exactly.
TEST(Mjcf, LinksAreUniformCylinders) {
  const control::PlantParams params = preset_plant("fma-2");
  Model model(params);
  const mjModel* m = model.model.get();
  double total_mass = 0.0;
  for (int j = 1; j <= params.fmas; ++j) {
    const control::FmaPhysics& fma = params.fma[j - 1];
    const double l = fma.length_m / fma.links;
    const double mass = fma.mass_kg / fma.links;
    const double r = fma.radius_m;
    for (int i = 1; i <= fma.links; ++i) {
      const int body = mj_name2id(m, mjOBJ_BODY, link_body_name(j, i).c_str());
      ASSERT_GE(body, 0);
      EXPECT_DOUBLE_EQ(m->body_mass[body], mass);
      EXPECT_DOUBLE_EQ(m->body_ipos[3 * body + 1], l / 2.0);
      EXPECT_NEAR(m->body_inertia[3 * body + 0], mass * (l * l / 12.0 + r * r / 4.0), 1e-20);
      EXPECT_NEAR(m->body_inertia[3 * body + 1], mass * r * r / 2.0, 1e-20);
      EXPECT_NEAR(m->body_inertia[3 * body + 2], mass * (l * l / 12.0 + r * r / 4.0), 1e-20);
      for (const char axis : {'x', 'z'}) {
        const int joint = mj_name2id(m, mjOBJ_JOINT, joint_name(j, i, axis).c_str());
        ASSERT_GE(joint, 0);
        EXPECT_DOUBLE_EQ(m->jnt_stiffness[joint], fma.links * fma.bending_stiffness_nm2 / fma.length_m);
        EXPECT_DOUBLE_EQ(m->dof_damping[m->jnt_dofadr[joint]], fma.joint_damping_nms);
        EXPECT_EQ(m->jnt_type[joint], mjJNT_HINGE);
      }
      total_mass += m->body_mass[body];
    }
    const int coil = mj_name2id(m, mjOBJ_BODY, coil_body_name(j).c_str());
    ASSERT_GE(coil, 0);
    EXPECT_DOUBLE_EQ(m->body_mass[coil], fma.tip_mass_kg);
    total_mass += m->body_mass[coil];
  }
  EXPECT_NEAR(total_mass, 2.0 * (params.fma[0].mass_kg + params.fma[0].tip_mass_kg), 1e-15);
}

// Unbent along +y; FMA 2 starts at FMA 1's tip.
TEST(Mjcf, RestPoseAlongY) {
  const control::PlantParams params = preset_plant("fma-2");
  Model model(params);
  mj_forward(model.model.get(), model.data.get());
  const double l = params.fma[0].length_m;
  for (int j = 1; j <= 2; ++j) {
    const control::Pose tip = site_pose(model.model.get(), model.data.get(), tip_site_name(j));
    EXPECT_NEAR((tip.position_m - control::Vec3(0.0, j * l, 0.0)).norm(), 0.0, 1e-15);
    EXPECT_NEAR((tip.rotation - control::Mat3::Identity()).norm(), 0.0, 1e-15);
  }
}

// Equal joint angles are constant curvature: the tip pose is control::tip_poses' with n = links,
// for bends about a single hinge axis (phi = 0 towards +x, phi = pi/2 towards +z) and planar.
TEST(Mjcf, FramesMatchControlKinematics) {
  struct Case {
    const char* preset;
    double theta;
    double phi;
  };
  for (const Case& c : {Case{"paper-sim", 0.9, 0.0}, Case{"paper-sim", -0.7, 0.0}, Case{"fma-2", 1.2, 0.0},
                        Case{"fma-2", 0.8, std::numbers::pi / 2.0}, Case{"fma-2", 0.8, -std::numbers::pi / 2.0}}) {
    const control::PlantParams params = preset_plant(c.preset);
    Model model(params);
    const mjModel* m = model.model.get();
    mjData* d = model.data.get();
    control::ChainModel chain;
    chain.fmas = params.fmas;
    chain.planar = params.planar;
    chain.n = params.fma[0].links;
    control::JointVars vars;
    for (int j = 1; j <= params.fmas; ++j) {
      chain.length_m[j - 1] = params.fma[j - 1].length_m;
      vars.theta_rad[j - 1] = c.theta * (j == 1 ? 1.0 : -0.5);  // FMA 2 bends back
      vars.phi_rad[j - 1] = c.phi;
      const double q = vars.theta_rad[j - 1] / chain.n;
      for (int i = 1; i <= chain.n; ++i) {
        if (!params.planar) {
          const int jx = mj_name2id(m, mjOBJ_JOINT, joint_name(j, i, 'x').c_str());
          d->qpos[m->jnt_qposadr[jx]] = q * std::sin(c.phi);
        }
        const int jz = mj_name2id(m, mjOBJ_JOINT, joint_name(j, i, 'z').c_str());
        d->qpos[m->jnt_qposadr[jz]] = q * std::cos(c.phi);
      }
    }
    mj_forward(m, d);
    std::array<control::Pose, control::kMaxFmas> expected;
    control::tip_poses(chain, vars, expected);
    for (int j = 1; j <= params.fmas; ++j) {
      const control::Pose tip = site_pose(m, d, tip_site_name(j));
      EXPECT_NEAR((tip.position_m - expected[j - 1].position_m).norm(), 0.0, 1e-12 * chain.length_m[0])
          << c.preset << " theta " << c.theta << " phi " << c.phi << " fma " << j;
      EXPECT_NEAR((tip.rotation - expected[j - 1].rotation).norm(), 0.0, 1e-12)
          << c.preset << " theta " << c.theta << " phi " << c.phi << " fma " << j;
    }
  }
}

// Planar chain of uniform rods, joints about -z, absolute link angle psi_i = q_1 + .. + q_i
// measured from +y towards +x: link i points along (sin psi_i, cos psi_i).
// M(q) = sum_i m_i Jv_i^T Jv_i + Izz_i Jw_i^T Jw_i.
std::vector<double> planar_mass_matrix(const std::vector<double>& q, double length, double mass, double radius) {
  const int n = static_cast<int>(q.size());
  const double l = length / n;
  const double m = mass / n;
  const double izz = m * (l * l / 12.0 + radius * radius / 4.0);
  std::vector<double> psi(n);
  double sum = 0.0;
  for (int i = 0; i < n; ++i) psi[i] = (sum += q[i]);
  std::vector<double> result(n * n, 0.0);
  for (int i = 0; i < n; ++i) {
    // d COM_i / d q_k for k <= i: the links from k to i-1 in full, link i to its middle, each
    // turned by 90 deg (d/dpsi of (sin, cos) is (cos, -sin)).
    std::vector<double> jx(n, 0.0), jy(n, 0.0);
    for (int k = 0; k <= i; ++k) {
      for (int mm = k; mm < i; ++mm) {
        jx[k] += l * std::cos(psi[mm]);
        jy[k] -= l * std::sin(psi[mm]);
      }
      jx[k] += l / 2.0 * std::cos(psi[i]);
      jy[k] -= l / 2.0 * std::sin(psi[i]);
    }
    for (int a = 0; a < n; ++a) {
      for (int b = 0; b < n; ++b) {
        const double jw = (a <= i && b <= i) ? 1.0 : 0.0;
        result[a * n + b] += m * (jx[a] * jx[b] + jy[a] * jy[b]) + izz * jw;
      }
    }
  }
  return result;
}

TEST(Mjcf, PaperSimMassMatrixIsThePlanarChain) {
  const control::PlantParams params = preset_plant("paper-sim");
  Model model(params);
  const mjModel* m = model.model.get();
  mjData* d = model.data.get();
  ASSERT_EQ(m->nv, 3);
  const control::FmaPhysics& fma = params.fma[0];
  for (const std::vector<double>& q : std::vector<std::vector<double>>{
           {0.0, 0.0, 0.0}, {0.3, -0.5, 0.8}, {1.2, 0.4, -0.9}, {-0.2, -1.4, 2.5}, {3.0, 0.1, 1.0}}) {
    for (int i = 0; i < 3; ++i) d->qpos[i] = q[i];
    mj_forward(m, d);
    std::vector<double> full(9);
    mj_fullM(m, full.data(), d->qM);
    const std::vector<double> expected = planar_mass_matrix(q, fma.length_m, fma.mass_kg, fma.radius_m);
    double scale = 0.0;
    for (double v : expected) scale = std::max(scale, std::abs(v));
    for (int k = 0; k < 9; ++k) {
      EXPECT_NEAR(full[k], expected[k], 1e-9 * scale)
          << "q = (" << q[0] << ", " << q[1] << ", " << q[2] << "), entry " << k;
    }
  }
}

TEST(Mjcf, RejectsBadParameters) {
  control::PlantParams params = preset_plant("fma-1");
  params.fmas = 3;
  EXPECT_THROW(make_mjcf(params), std::invalid_argument);
  params = preset_plant("fma-1");
  params.fma[0].links = 0;
  EXPECT_THROW(make_mjcf(params), std::invalid_argument);
  params = preset_plant("fma-1");
  params.fma[0].bending_stiffness_nm2 = 0.0;
  EXPECT_THROW(make_mjcf(params), std::invalid_argument);
  params = preset_plant("fma-1");
  params.timestep_s = -1.0;
  EXPECT_THROW(make_mjcf(params), std::invalid_argument);
}

TEST(Mjcf, MuJoCoErrorsBecomeExceptions) {
  try {
    load_mjcf("<mujoco><worldbody><body><joint type=\"nonsense\"/></body></worldbody></mujoco>");
    FAIL() << "no exception";
  } catch (const std::runtime_error& error) {
    EXPECT_NE(std::string(error.what()).find("mujoco:"), std::string::npos);
    EXPECT_GT(std::string(error.what()).size(), std::string("mujoco: ").size()) << error.what();
  }
}

// make_model hands out copies of an earlier compile of the same text (a sweep builds a plant per
// run): each its own model, equal to a fresh compile in every array.
TEST(Mjcf, RepeatedModelsAreIndependentCopiesOfTheSameCompile) {
  for (const char* name : {"fma-1", "fma-2"}) {
    const control::PlantParams params = preset_plant(name);
    const ModelPtr fresh = load_mjcf(make_mjcf(params));
    const ModelPtr a = make_model(params);
    const ModelPtr b = make_model(params);
    ASSERT_NE(a.get(), b.get());
    ASSERT_EQ(a->nbuffer, fresh->nbuffer) << name;
    ASSERT_EQ(b->nbuffer, fresh->nbuffer) << name;
    EXPECT_EQ(std::memcmp(a->buffer, fresh->buffer, static_cast<std::size_t>(fresh->nbuffer)), 0) << name;
    EXPECT_EQ(std::memcmp(b->buffer, fresh->buffer, static_cast<std::size_t>(fresh->nbuffer)), 0) << name;
    EXPECT_EQ(a->opt.timestep, fresh->opt.timestep) << name;
    // Independent: changing one leaves the next copy as compiled.
    a->body_mass[1] *= 2.0;
    const ModelPtr c = make_model(params);
    EXPECT_EQ(c->body_mass[1], fresh->body_mass[1]) << name;
  }
  // Other parameters, another model.
  control::PlantParams heavier = preset_plant("fma-1");
  heavier.fma[0].mass_kg *= 2.0;
  EXPECT_NE(make_model(heavier)->body_mass[1], make_model(preset_plant("fma-1"))->body_mass[1]);
}

}  // namespace
}  // namespace softarm::hardware
