#include "hardware/mjcf.hpp"

#include <array>
#include <charconv>
#include <cmath>
#include <cstring>
#include <mutex>
#include <stdexcept>
#include <string_view>
#include <vector>

namespace softarm::hardware {
namespace {

constexpr const char* kVfsFileName = "softarm_plant.xml";

// Shortest text that parses back to the same double: the model gets the parameters exactly.
std::string num(double value) {
  std::array<char, 32> buffer{};
  const auto result = std::to_chars(buffer.data(), buffer.data() + buffer.size(), value);
  return std::string(buffer.data(), result.ptr);
}

std::string vec3(double x, double y, double z) { return num(x) + " " + num(y) + " " + num(z); }

void require(bool ok, const std::string& what) {
  if (!ok) throw std::invalid_argument("plant parameters: " + what);
}

bool positive(double value) { return std::isfinite(value) && value > 0.0; }

void validate(const control::PlantParams& params) {
  require(params.fmas >= 1 && params.fmas <= control::kMaxFmas, "fmas must be 1 or 2");
  require(positive(params.timestep_s), "timestep_s must be > 0");
  for (int j = 0; j < params.fmas; ++j) {
    const control::FmaPhysics& fma = params.fma[j];
    const std::string which = "fma " + std::to_string(j + 1) + ": ";
    require(fma.links >= 1, which + "links must be >= 1");
    require(positive(fma.length_m), which + "length_m must be > 0");
    require(positive(fma.radius_m), which + "radius_m must be > 0");
    require(positive(fma.mass_kg), which + "mass_kg must be > 0");
    require(positive(fma.bending_stiffness_nm2), which + "bending_stiffness_nm2 must be > 0");
    require(std::isfinite(fma.joint_damping_nms) && fma.joint_damping_nms >= 0.0,
            which + "joint_damping_nms must be >= 0");
    require(std::isfinite(fma.tip_mass_kg) && fma.tip_mass_kg >= 0.0, which + "tip_mass_kg must be >= 0");
    require(std::isfinite(fma.moment_per_u_nm), which + "moment_per_u_nm must be finite");
  }
}

void indent(std::string& xml, int depth) { xml.append(static_cast<std::size_t>(2 * depth), ' '); }

}  // namespace

std::string link_body_name(int fma, int link) { return "fma" + std::to_string(fma) + "_link" + std::to_string(link); }

std::string joint_name(int fma, int link, char axis) { return link_body_name(fma, link) + "_" + axis; }

std::string tip_site_name(int fma) { return "fma" + std::to_string(fma) + "_tip"; }

std::string coil_body_name(int fma) { return "fma" + std::to_string(fma) + "_coil"; }

std::string make_mjcf(const control::PlantParams& params) {
  validate(params);

  std::string xml;
  xml += "<mujoco model=\"softarm\">\n";
  // Inertias are written explicitly below; geoms only draw the links.
  xml += "  <compiler angle=\"radian\" inertiafromgeom=\"false\"/>\n";
  // Euler integrates the joint damping implicitly; stiffness stays explicit (see the stability
  // note in sim_plant.hpp).
  xml += "  <option timestep=\"" + num(params.timestep_s) + "\" integrator=\"Euler\" gravity=\"" +
         vec3(0.0, 0.0, params.gravity ? -9.81 : 0.0) + "\">\n";
  xml += "    <flag contact=\"disable\"/>\n";
  xml += "  </option>\n";
  xml += "  <default>\n";
  xml += "    <geom contype=\"0\" conaffinity=\"0\" group=\"1\"/>\n";
  xml += "    <joint type=\"hinge\" limited=\"false\" springref=\"0\" armature=\"0\"/>\n";
  xml += "  </default>\n";
  xml += "  <worldbody>\n";

  int depth = 2;
  int open_bodies = 0;
  double parent_length = 0.0;  // FMA 1 starts at the origin
  for (int j = 0; j < params.fmas; ++j) {
    const control::FmaPhysics& fma = params.fma[j];
    const double link_length = fma.length_m / fma.links;
    const double link_mass = fma.mass_kg / fma.links;
    const double r = fma.radius_m;
    // Uniform solid cylinder along y: axial m r^2/2, transverse m (l^2/12 + r^2/4).
    const double axial = link_mass * r * r / 2.0;
    const double transverse = link_mass * (link_length * link_length / 12.0 + r * r / 4.0);
    // Joints in series: links*EI/L each makes the chain's end rotation M L / EI.
    const double stiffness = fma.links * fma.bending_stiffness_nm2 / fma.length_m;
    const std::string joint_attrs =
        "stiffness=\"" + num(stiffness) + "\" damping=\"" + num(fma.joint_damping_nms) + "\"";

    for (int i = 1; i <= fma.links; ++i) {
      // Every link starts at the end of its parent (FMA 2's first link at FMA 1's tip).
      indent(xml, depth);
      xml += "<body name=\"" + link_body_name(j + 1, i) + "\" pos=\"" + vec3(0.0, parent_length, 0.0) + "\">\n";
      parent_length = link_length;
      ++open_bodies;
      ++depth;
      indent(xml, depth);
      xml += "<inertial pos=\"" + vec3(0.0, link_length / 2.0, 0.0) + "\" mass=\"" + num(link_mass) +
             "\" diaginertia=\"" + vec3(transverse, axial, transverse) + "\"/>\n";
      if (!params.planar) {
        indent(xml, depth);
        xml += "<joint name=\"" + joint_name(j + 1, i, 'x') + "\" axis=\"1 0 0\" " + joint_attrs + "/>\n";
      }
      indent(xml, depth);
      xml += "<joint name=\"" + joint_name(j + 1, i, 'z') + "\" axis=\"0 0 -1\" " + joint_attrs + "/>\n";
      indent(xml, depth);
      xml += "<geom type=\"cylinder\" fromto=\"" + vec3(0.0, 0.0, 0.0) + " " + vec3(0.0, link_length, 0.0) +
             "\" size=\"" + num(r) + "\"/>\n";
    }
    // Inside FMA j's last link: the tip frame, and the coil as a point-ish mass of its own
    // (folding it into the link's inertial would make that link non-uniform).
    indent(xml, depth);
    xml += "<site name=\"" + tip_site_name(j + 1) + "\" pos=\"" + vec3(0.0, link_length, 0.0) + "\" size=\"" +
           num(fma.radius_m / 4.0) + "\"/>\n";
    if (fma.tip_mass_kg > 0.0) {
      const double coil_inertia = 0.4 * fma.tip_mass_kg * kCoilRadius_m * kCoilRadius_m;
      indent(xml, depth);
      xml += "<body name=\"" + coil_body_name(j + 1) + "\" pos=\"" + vec3(0.0, link_length, 0.0) + "\">\n";
      indent(xml, depth + 1);
      xml += "<inertial pos=\"0 0 0\" mass=\"" + num(fma.tip_mass_kg) + "\" diaginertia=\"" +
             vec3(coil_inertia, coil_inertia, coil_inertia) + "\"/>\n";
      indent(xml, depth);
      xml += "</body>\n";
    }
  }
  for (; open_bodies > 0; --open_bodies) {
    --depth;
    indent(xml, depth);
    xml += "</body>\n";
  }
  xml += "  </worldbody>\n";
  xml += "</mujoco>\n";
  return xml;
}

ModelPtr load_mjcf(const std::string& xml) {
  // mjVFS holds fixed arrays of file names (megabytes): never on the stack.
  auto vfs = std::make_unique<mjVFS>();
  mj_defaultVFS(vfs.get());
  struct VfsCleanup {
    mjVFS* vfs;
    ~VfsCleanup() { mj_deleteVFS(vfs); }
  } cleanup{vfs.get()};

  const int size = static_cast<int>(xml.size());
  if (mj_makeEmptyFileVFS(vfs.get(), kVfsFileName, size) != 0) {
    throw std::runtime_error("mujoco: cannot make the in-memory model file");
  }
  const int index = mj_findFileVFS(vfs.get(), kVfsFileName);
  if (index < 0) throw std::runtime_error("mujoco: in-memory model file not found");
  std::memcpy(vfs->filedata[index], xml.data(), xml.size());

  std::array<char, 1024> error{};
  // MuJoCo 2.2's XML loader keeps a global model for mj_saveLastXML: one load at a time (a sweep
  // builds plants on several threads).
  static std::mutex load_mutex;
  std::lock_guard lock(load_mutex);
  ModelPtr model(mj_loadXML(kVfsFileName, vfs.get(), error.data(), static_cast<int>(error.size())));
  if (!model) throw std::runtime_error(std::string("mujoco: ") + error.data());
  return model;
}

ModelPtr make_model(const control::PlantParams& params) {
  // The XML compile costs about a millisecond, the copy tens of microseconds: a sweep builds one
  // plant per run from the same few parameter sets. Same text, same compiled model, so a copy of
  // an earlier compile is the model a new compile would give, value for value.
  struct Compiled {
    std::string xml;
    ModelPtr model;
  };
  static std::mutex cache_mutex;
  static std::vector<Compiled> cache;  // newest last, at most kCached
  constexpr std::size_t kCached = 8;
  std::string xml = make_mjcf(params);
  {
    std::lock_guard lock(cache_mutex);
    for (const Compiled& c : cache) {
      if (c.xml != xml) continue;
      ModelPtr copy(mj_copyModel(nullptr, c.model.get()));
      if (!copy) throw std::runtime_error("mujoco: mj_copyModel failed");
      return copy;
    }
  }
  ModelPtr model = load_mjcf(xml);
  ModelPtr kept(mj_copyModel(nullptr, model.get()));
  if (kept) {
    std::lock_guard lock(cache_mutex);
    if (cache.size() == kCached) cache.erase(cache.begin());
    cache.push_back(Compiled{std::move(xml), std::move(kept)});
  }
  return model;
}

}  // namespace softarm::hardware
