// Tip kinematics of the rigid-link model (2) with q_i = theta/n (constant curvature).
#include "control/kinematics.hpp"

#include <algorithm>
#include <cmath>

namespace softarm::control {
namespace {

constexpr double kJacobianStep = 1e-6;     // rad: central differences, error ~ step^2 * |tip|
constexpr double kPhiUndefinedRad = 1e-6;  // below this theta the bending plane is noise

int clamp_fmas(int fmas) noexcept { return std::clamp(fmas, 1, kMaxFmas); }

// Displacement of an FMA's tip in its own base frame. Link i points along
// R(i theta/n) e_y = cos(i theta/n) e_y + sin(i theta/n) d(phi) (Rodrigues with a _|_ e_y and
// a x e_y = d), so the tip is (L/n) sum_i of those.
Vec3 local_tip(double length_m, int n, double theta_rad, double phi_rad) noexcept {
  const double link_m = length_m / n;
  double along_y = 0.0;
  double along_d = 0.0;
  for (int i = 1; i <= n; ++i) {
    const double q = i * theta_rad / n;
    along_y += std::cos(q);
    along_d += std::sin(q);
  }
  return Vec3(link_m * along_d * std::cos(phi_rad), link_m * along_y, link_m * along_d * std::sin(phi_rad));
}

}  // namespace

ChainModel chain_model(const Preset& preset) {
  ChainModel chain;
  chain.fmas = clamp_fmas(preset.fmas);
  chain.planar = preset.planar;
  chain.n = std::max(1, preset.model.n);
  for (int j = 0; j < chain.fmas; ++j) chain.length_m[j] = preset.model.length_m;
  return chain;
}

// Rodrigues: R = cos I + sin [a]x + (1 - cos) a a^T with a = (sin phi, 0, -cos phi).
Mat3 bend_rotation(double theta_rad, double phi_rad) noexcept {
  const double c = std::cos(theta_rad);
  const double s = std::sin(theta_rad);
  const double ax = std::sin(phi_rad);
  const double az = -std::cos(phi_rad);
  const double v = 1.0 - c;
  Mat3 r;
  r << c + v * ax * ax, -s * az, v * ax * az, s * az, c, -s * ax, v * ax * az, s * ax, c + v * az * az;
  return r;
}

void tip_poses(const ChainModel& chain, const JointVars& q, std::array<Pose, kMaxFmas>& out) noexcept {
  const int fmas = clamp_fmas(chain.fmas);
  const int n = std::max(1, chain.n);
  Vec3 base_m = Vec3::Zero();
  Mat3 base_rotation = Mat3::Identity();
  for (int j = 0; j < kMaxFmas; ++j) {
    if (j >= fmas) {
      out[j] = Pose{};
      continue;
    }
    const double phi = chain.planar ? 0.0 : q.phi_rad[j];
    const double theta = q.theta_rad[j];
    out[j].position_m = base_m + base_rotation * local_tip(chain.length_m[j], n, theta, phi);
    out[j].rotation = base_rotation * bend_rotation(theta, phi);
    base_m = out[j].position_m;
    base_rotation = out[j].rotation;
  }
}

std::vector<std::vector<Vec3>> backbone_points(const ChainModel& chain, const JointVars& q) {
  const int fmas = clamp_fmas(chain.fmas);
  const int n = std::max(1, chain.n);
  std::vector<std::vector<Vec3>> out(static_cast<std::size_t>(fmas));
  Vec3 base_m = Vec3::Zero();
  Mat3 base_rotation = Mat3::Identity();
  for (int j = 0; j < fmas; ++j) {
    const double phi = chain.planar ? 0.0 : q.phi_rad[j];
    const double theta = q.theta_rad[j];
    std::vector<Vec3>& points = out[static_cast<std::size_t>(j)];
    points.reserve(static_cast<std::size_t>(n) + 1);
    points.push_back(base_m);
    // The first i links of the FMA are the tip of an FMA i/n as long with rotation i theta/n.
    for (int i = 1; i <= n; ++i) {
      const double part_m = chain.length_m[j] * i / n;
      points.push_back(base_m + base_rotation * local_tip(part_m, i, theta * i / n, phi));
    }
    base_m = points.back();
    base_rotation = base_rotation * bend_rotation(theta, phi);
  }
  return out;
}

Vec3 tip_position(const ChainModel& chain, const JointVars& q) noexcept {
  std::array<Pose, kMaxFmas> poses;
  tip_poses(chain, q, poses);
  return poses[clamp_fmas(chain.fmas) - 1].position_m;
}

void bending_from_poses(const std::array<Pose, kMaxFmas>& tips, int fmas, bool planar,
                        const std::array<double, kMaxFmas>& phi_prev, JointVars& out) noexcept {
  fmas = clamp_fmas(fmas);
  for (int j = 0; j < kMaxFmas; ++j) {
    if (j >= fmas) {
      out.theta_rad[j] = 0.0;
      out.phi_rad[j] = phi_prev[j];
      continue;
    }
    // Tip axis of FMA j in its base frame (the previous FMA's measured tip frame).
    const Vec3 axis =
        j == 0 ? Vec3(tips[0].rotation.col(1)) : Vec3(tips[j - 1].rotation.transpose() * tips[j].rotation.col(1));
    if (planar) {
      out.theta_rad[j] = std::atan2(axis.x(), axis.y());
      out.phi_rad[j] = 0.0;
      continue;
    }
    // atan2 of (sin, cos) rather than acos(y): equal for a unit axis, but keeps full precision
    // near theta = 0 and tolerates slightly non-orthonormal measured rotations.
    const double lateral = std::hypot(axis.x(), axis.z());
    out.theta_rad[j] = std::atan2(lateral, axis.y());
    out.phi_rad[j] = out.theta_rad[j] < kPhiUndefinedRad ? phi_prev[j] : std::atan2(axis.z(), axis.x());
  }
}

Eigen::Matrix<double, 3, kMaxChannels> channel_jacobian(const ChainModel& chain, const JointVars& q,
                                                        const std::array<ObserverChannel, kMaxChannels>& channels,
                                                        int channel_count) noexcept {
  Eigen::Matrix<double, 3, kMaxChannels> jacobian = Eigen::Matrix<double, 3, kMaxChannels>::Zero();
  const int fmas = clamp_fmas(chain.fmas);
  const int count = std::clamp(channel_count, 0, kMaxChannels);
  for (int c = 0; c < count; ++c) {
    const ObserverChannel& channel = channels[c];
    if (channel.fma < 0 || channel.fma >= fmas) continue;
    JointVars plus = q;
    JointVars minus = q;
    auto& plus_var =
        channel.variable == ObserverChannel::Variable::kTheta ? plus.theta_rad[channel.fma] : plus.phi_rad[channel.fma];
    auto& minus_var = channel.variable == ObserverChannel::Variable::kTheta ? minus.theta_rad[channel.fma]
                                                                            : minus.phi_rad[channel.fma];
    plus_var += kJacobianStep;
    minus_var -= kJacobianStep;
    jacobian.col(c) = (tip_position(chain, plus) - tip_position(chain, minus)) / (2.0 * kJacobianStep);
  }
  return jacobian;
}

}  // namespace softarm::control
