#include "server/foxglove_channels.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstring>
#include <string>

#include <nlohmann/json.hpp>

namespace softarm::server::foxglove {
namespace {

// Pieces of Foxglove's schemas (@foxglove/schemas, jsonschema), shared by the three that use them.
const std::string kTime = R"({"type":"object","title":"time","properties":{"sec":{"type":"integer","minimum":0},)"
                          R"("nsec":{"type":"integer","minimum":0,"maximum":999999999}}})";
const std::string kVector3 =
    R"({"title":"foxglove.Vector3","type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},)"
    R"("z":{"type":"number"}},"required":["x","y","z"]})";
const std::string kPoint3 =
    R"({"title":"foxglove.Point3","type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},)"
    R"("z":{"type":"number"}},"required":["x","y","z"]})";
const std::string kQuaternion =
    R"({"title":"foxglove.Quaternion","type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},)"
    R"("z":{"type":"number"},"w":{"type":"number"}},"required":["x","y","z","w"]})";
const std::string kPose = R"({"title":"foxglove.Pose","type":"object","properties":{"position":)" + kVector3 +
                          R"(,"orientation":)" + kQuaternion + R"(},"required":["position","orientation"]})";
const std::string kColor =
    R"({"title":"foxglove.Color","type":"object","properties":{"r":{"type":"number"},"g":{"type":"number"},)"
    R"("b":{"type":"number"},"a":{"type":"number"}},"required":["r","g","b","a"]})";

const std::string kNumberOrNull = R"({"type":["number","null"]})";
const std::string kVec3Array = R"({"type":"array","items":{"type":["number","null"]},"minItems":3,"maxItems":3})";

const std::string kStateSchema =
    R"({"title":"softarm.State","description":"softarm's state message (SPEC section 5) at one control tick",)"
    R"("type":"object","properties":{"seq":{"type":"integer"},"t_s":)" +
    kNumberOrNull +
    R"(,"trial_id":{"type":["integer","null"]},"mode":{"type":"string","enum":["idle","running","estop","fault"]},)"
    R"("estimator":{"type":"string"},"tip_m":)" +
    kVec3Array + R"(,"target_m":)" + kVec3Array +
    R"(,"true_tip_m":{"type":["array","null"],"items":{"type":["number","null"]}},)"
    R"("segments":{"type":"array","items":{"type":"object","properties":{"theta_rad":)" +
    kNumberOrNull + R"(,"phi_rad":)" + kNumberOrNull + R"(,"theta_hat_rad":)" + kNumberOrNull + R"(,"phi_hat_rad":)" +
    kNumberOrNull + R"(,"u":)" + kNumberOrNull + R"(,"delta_hat":)" + kNumberOrNull + R"(,"pressure_kpa":)" +
    kVec3Array +
    R"(},"required":["theta_rad","phi_rad","theta_hat_rad","phi_hat_rad","u","delta_hat","pressure_kpa"]}},)"
    R"("anti_windup":{"type":"boolean"},"shaping":{"type":"boolean"},"loop":{"type":"object"},)"
    R"("tracker_frame_age_s":)" +
    kNumberOrNull +
    R"(,"force_active":{"type":"boolean"},"safety":{"type":"string"},)"
    R"("fault":{"type":["string","null"]},"path":{"type":["object","null"]},"storage":{"type":"object"}},)"
    R"("required":["seq","t_s","trial_id","mode","estimator","tip_m","target_m","segments"]})";

const std::string kPoseInFrameSchema =
    R"({"title":"foxglove.PoseInFrame","description":"A timestamped pose for an object or reference frame in 3D space",)"
    R"("type":"object","properties":{"timestamp":)" +
    kTime + R"(,"frame_id":{"type":"string"},"pose":)" + kPose + R"(},"required":["timestamp","frame_id","pose"]})";

const std::string kLineSchema =
    R"({"title":"foxglove.LinePrimitive","type":"object","properties":{"type":{"title":"foxglove.LineType",)"
    R"("oneOf":[{"title":"LINE_STRIP","const":0},{"title":"LINE_LOOP","const":1},{"title":"LINE_LIST","const":2}]},)"
    R"("pose":)" +
    kPose +
    R"(,"thickness":{"type":"number"},"scale_invariant":{"type":"boolean"},)"
    R"("points":{"type":"array","items":)" +
    kPoint3 + R"(},"color":)" + kColor + R"(,"colors":{"type":"array","items":)" + kColor +
    R"(},"indices":{"type":"array","items":{"type":"integer","minimum":0}}},)"
    R"("required":["type","pose","thickness","scale_invariant","points","color","colors","indices"]})";
const std::string kSphereSchema = R"({"title":"foxglove.SpherePrimitive","type":"object","properties":{"pose":)" +
                                  kPose + R"(,"size":)" + kVector3 + R"(,"color":)" + kColor +
                                  R"(},"required":["pose","size","color"]})";
// softarm sends no arrows, cubes, cylinders, triangles, texts or models: those stay empty arrays.
const std::string kSceneUpdateSchema =
    R"({"title":"foxglove.SceneUpdate","description":"An update to the entities displayed in a 3D scene","type":"object",)"
    R"("properties":{"deletions":{"type":"array","items":{"title":"foxglove.SceneEntityDeletion","type":"object",)"
    R"("properties":{"timestamp":)" +
    kTime +
    R"(,"type":{"title":"foxglove.SceneEntityDeletionType",)"
    R"("oneOf":[{"title":"MATCHING_ID","const":0},{"title":"ALL","const":1}]},"id":{"type":"string"}},)"
    R"("required":["timestamp","type","id"]}},"entities":{"type":"array","items":{"title":"foxglove.SceneEntity",)"
    R"("type":"object","properties":{"timestamp":)" +
    kTime +
    R"(,"frame_id":{"type":"string"},"id":{"type":"string"},)"
    R"("lifetime":{"type":"object","title":"duration","properties":{"sec":{"type":"integer"},)"
    R"("nsec":{"type":"integer","minimum":0,"maximum":999999999}}},"frame_locked":{"type":"boolean"},)"
    R"("metadata":{"type":"array","items":{"title":"foxglove.KeyValuePair","type":"object",)"
    R"("properties":{"key":{"type":"string"},"value":{"type":"string"}},"required":["key","value"]}},)"
    R"("arrows":{"type":"array","maxItems":0},"cubes":{"type":"array","maxItems":0},"spheres":{"type":"array","items":)" +
    kSphereSchema + R"(},"cylinders":{"type":"array","maxItems":0},"lines":{"type":"array","items":)" + kLineSchema +
    R"(},"triangles":{"type":"array","maxItems":0},"texts":{"type":"array","maxItems":0},"models":{"type":"array","maxItems":0}},)"
    R"("required":["timestamp","frame_id","id","lifetime","frame_locked","metadata","arrows","cubes","spheres",)"
    R"("cylinders","lines","triangles","texts","models"]}}},"required":["deletions","entities"]})";

const std::string kLogSchema =
    R"({"title":"foxglove.Log","description":"A log message","type":"object","properties":{"timestamp":)" + kTime +
    R"(,"level":{"title":"foxglove.LogLevel","oneOf":[{"title":"UNKNOWN","const":0},{"title":"DEBUG","const":1},)"
    R"({"title":"INFO","const":2},{"title":"WARNING","const":3},{"title":"ERROR","const":4},{"title":"FATAL","const":5}]},)"
    R"("message":{"type":"string"},"name":{"type":"string"},"file":{"type":"string"},)"
    R"("line":{"type":"integer","minimum":0}},"required":["timestamp","level","message","name","file","line"]})";

void append_int(std::int64_t v, std::string& out) {
  char buffer[24];
  const auto result = std::to_chars(buffer, buffer + sizeof buffer, v);
  out.append(buffer, result.ptr);
}

void append_uint(std::uint64_t v, std::string& out) {
  char buffer[24];
  const auto result = std::to_chars(buffer, buffer + sizeof buffer, v);
  out.append(buffer, result.ptr);
}

// The per-sample encoders (state, pose) write into room reserved up front: a memcpy per literal
// and to_chars per number, no capacity check per piece (half their cost with std::string +=).
class RawWriter {
 public:
  // Reserves `most` bytes at the end of out; done() trims to what was written.
  RawWriter(std::string& out, std::size_t most) : out_(out), start_(out.size()) {
    out_.resize(start_ + most);
    p_ = out_.data() + start_;
  }
  RawWriter(const RawWriter&) = delete;
  RawWriter& operator=(const RawWriter&) = delete;
  ~RawWriter() { out_.resize(static_cast<std::size_t>(p_ - out_.data())); }

  template <std::size_t N>
  void lit(const char (&text)[N]) noexcept {
    std::memcpy(p_, text, N - 1);
    p_ += N - 1;
  }
  void text(std::string_view t) noexcept {
    std::memcpy(p_, t.data(), t.size());
    p_ += t.size();
  }
  void ch(char c) noexcept { *p_++ = c; }
  void num(double v) noexcept {
    if (!std::isfinite(v)) {
      lit("null");
      return;
    }
    p_ = std::to_chars(p_, p_ + kNumberBytes, v).ptr;
  }
  void integer(std::int64_t v) noexcept { p_ = std::to_chars(p_, p_ + kNumberBytes, v).ptr; }
  void unsigned_integer(std::uint64_t v) noexcept { p_ = std::to_chars(p_, p_ + kNumberBytes, v).ptr; }
  void vec(const control::Vec3& v) noexcept {
    ch('[');
    num(v.x());
    ch(',');
    num(v.y());
    ch(',');
    num(v.z());
    ch(']');
  }
  void time(std::uint64_t stamp_ns) noexcept {
    lit("{\"sec\":");
    unsigned_integer(stamp_ns / 1000000000u);
    lit(",\"nsec\":");
    unsigned_integer(stamp_ns % 1000000000u);
    ch('}');
  }

  static constexpr std::size_t kNumberBytes = 25;  // "-1.2345678901234567e-308", an int64

 private:
  std::string& out_;
  std::size_t start_;
  char* p_;
};

void append_xyz(double x, double y, double z, std::string& out) {
  out += "{\"x\":";
  append_json_number(x, out);
  out += ",\"y\":";
  append_json_number(y, out);
  out += ",\"z\":";
  append_json_number(z, out);
  out += '}';
}

void append_pose_at(const control::Vec3& p, std::string& out) {
  out += "{\"position\":";
  append_xyz(p.x(), p.y(), p.z(), out);
  out += ",\"orientation\":{\"x\":0,\"y\":0,\"z\":0,\"w\":1}}";
}

struct Rgba {
  double r, g, b, a;
};

void append_color(const Rgba& c, std::string& out) {
  out += "{\"r\":";
  append_json_number(c.r, out);
  out += ",\"g\":";
  append_json_number(c.g, out);
  out += ",\"b\":";
  append_json_number(c.b, out);
  out += ",\"a\":";
  append_json_number(c.a, out);
  out += '}';
}

void append_sphere(const control::Vec3& p, double diameter_m, const Rgba& color, std::string& out) {
  out += "{\"pose\":";
  append_pose_at(p, out);
  out += ",\"size\":";
  append_xyz(diameter_m, diameter_m, diameter_m, out);
  out += ",\"color\":";
  append_color(color, out);
  out += '}';
}

// The dashboard's colours (web/css): backbone grey-blue, tip blue, target red.
constexpr Rgba kBackboneColor{0.36, 0.42, 0.52, 1.0};
constexpr Rgba kTipColor{0.12, 0.47, 0.85, 1.0};
constexpr Rgba kTargetColor{0.85, 0.2, 0.16, 0.9};
constexpr Rgba kWorkspaceColor{0.5, 0.5, 0.5, 0.35};

// An entity's head up to its primitives: `spheres` and `lines` are appended by the caller.
void append_entity_head(std::string_view id, std::uint64_t stamp_ns, std::string& out) {
  out += "{\"timestamp\":";
  append_json_time(stamp_ns, out);
  out += ",\"frame_id\":";
  append_json_string(kFrameId, out);
  out += ",\"id\":";
  append_json_string(id, out);
  out +=
      ",\"lifetime\":{\"sec\":0,\"nsec\":0},\"frame_locked\":false,\"metadata\":[],\"arrows\":[],\"cubes\":[],"
      "\"cylinders\":[],\"triangles\":[],\"texts\":[],\"models\":[]";
}

double total_length_m(const control::ChainModel& chain) {
  double total = 0.0;
  for (int j = 0; j < chain.fmas; ++j) total += chain.length_m[j];
  return total > 0.0 ? total : 1.0;
}

}  // namespace

const std::array<Channel, kChannelCount>& channels() {
  static const std::array<Channel, kChannelCount> list{{
      {kStateTopic, "softarm.State", kStateSchema},
      {kTipTopic, "foxglove.PoseInFrame", kPoseInFrameSchema},
      {kTargetTopic, "foxglove.PoseInFrame", kPoseInFrameSchema},
      {kSceneTopic, "foxglove.SceneUpdate", kSceneUpdateSchema},
      {kEventsTopic, "foxglove.Log", kLogSchema},
  }};
  return list;
}

std::uint64_t to_ns(double t_s) noexcept {
  if (!std::isfinite(t_s) || t_s <= 0.0) return 0;
  constexpr double kMax = 1.8e10;  // s: below 2^64 ns
  return static_cast<std::uint64_t>(std::llround(std::min(t_s, kMax) * 1e9));
}

void append_json_number(double v, std::string& out) {
  if (!std::isfinite(v)) {
    out += "null";
    return;
  }
  char buffer[32];
  const auto result = std::to_chars(buffer, buffer + sizeof buffer, v);
  out.append(buffer, result.ptr);
}

void append_json_string(std::string_view s, std::string& out) {
  static constexpr char kHex[] = "0123456789abcdef";
  out += '"';
  for (const char ch : s) {
    const auto c = static_cast<unsigned char>(ch);
    switch (c) {
      case '"': out += "\\\""; break;
      case '\\': out += "\\\\"; break;
      case '\n': out += "\\n"; break;
      case '\r': out += "\\r"; break;
      case '\t': out += "\\t"; break;
      default:
        if (c < 0x20) {
          out += "\\u00";
          out += kHex[c >> 4];
          out += kHex[c & 0xf];
        } else {
          out += ch;  // UTF-8 passes through
        }
    }
  }
  out += '"';
}

void append_json_time(std::uint64_t stamp_ns, std::string& out) {
  out += "{\"sec\":";
  append_uint(stamp_ns / 1000000000u, out);
  out += ",\"nsec\":";
  append_uint(stamp_ns % 1000000000u, out);
  out += '}';
}

void append_state(const control::Sample& s, std::int64_t trial_id, std::string& out) {
  const int fmas = std::clamp(s.fmas, 1, control::kMaxFmas);
  // 10 numbers and 200 bytes of text outside the segments, 9 numbers and 120 bytes in each.
  RawWriter w(out, 256 + 10 * RawWriter::kNumberBytes + fmas * (160 + 9 * RawWriter::kNumberBytes));
  w.lit("{\"seq\":");
  w.integer(s.seq);
  w.lit(",\"t_s\":");
  w.num(s.t_s);
  w.lit(",\"trial_id\":");
  if (trial_id >= 0) {
    w.integer(trial_id);
  } else {
    w.lit("null");
  }
  w.lit(",\"mode\":\"");
  w.text(control::to_string(s.mode));
  w.lit("\",\"estimator\":\"");
  w.text(control::to_string(s.estimator));
  w.lit("\",\"tip_m\":");
  w.vec(s.tip_m);
  w.lit(",\"target_m\":");
  w.vec(s.target_m);
  w.lit(",\"segments\":[");
  for (int j = 0; j < fmas; ++j) {
    const control::FmaEstimate& e = s.fma[j];
    const control::FmaCommand& c = s.command[j];
    if (j > 0) w.ch(',');
    w.lit("{\"theta_rad\":");
    w.num(e.theta_rad);
    w.lit(",\"phi_rad\":");
    w.num(e.phi_rad);
    w.lit(",\"theta_hat_rad\":");
    w.num(e.theta_hat_rad);
    w.lit(",\"phi_hat_rad\":");
    w.num(e.phi_hat_rad);
    w.lit(",\"u\":");
    w.num(c.u);
    w.lit(",\"delta_hat\":");
    w.num(e.delta_hat);
    w.lit(",\"pressure_kpa\":[");
    w.num(c.pressure_kpa[0]);
    w.ch(',');
    w.num(c.pressure_kpa[1]);
    w.ch(',');
    w.num(c.pressure_kpa[2]);
    w.lit("]}");
  }
  w.lit("],\"true_tip_m\":");
  if (s.has_true_tip) {
    w.vec(s.true_tip_m);
  } else {
    w.lit("null");
  }
  w.ch('}');
}

void append_pose(const control::Vec3& p_m, std::uint64_t stamp_ns, std::string& out) {
  RawWriter w(out, 160 + 5 * RawWriter::kNumberBytes);
  w.lit("{\"timestamp\":");
  w.time(stamp_ns);
  w.lit(",\"frame_id\":\"base\",\"pose\":{\"position\":{\"x\":");
  w.num(p_m.x());
  w.lit(",\"y\":");
  w.num(p_m.y());
  w.lit(",\"z\":");
  w.num(p_m.z());
  w.lit("},\"orientation\":{\"x\":0,\"y\":0,\"z\":0,\"w\":1}}}");
}

SceneStyle scene_style(const control::ChainModel& chain) {
  const double length = total_length_m(chain);
  SceneStyle style;
  style.marker_m = 0.06 * length;
  style.line_m = 0.02 * length;
  style.point_m = 0.015 * length;
  return style;
}

void append_arm_scene(const control::ChainModel& chain, const control::Sample& s, std::uint64_t stamp_ns,
                      std::string& out) {
  const SceneStyle style = scene_style(chain);
  control::JointVars q;
  for (int j = 0; j < control::kMaxFmas; ++j) {
    q.theta_rad[j] = std::isfinite(s.fma[j].theta_rad) ? s.fma[j].theta_rad : 0.0;
    q.phi_rad[j] = std::isfinite(s.fma[j].phi_rad) ? s.fma[j].phi_rad : 0.0;
  }
  const std::vector<std::vector<control::Vec3>> fmas = control::backbone_points(chain, q);
  out += "{\"deletions\":[],\"entities\":[";
  append_entity_head("arm", stamp_ns, out);
  out += ",\"spheres\":[";
  append_sphere(s.tip_m, style.marker_m, kTipColor, out);
  out += ',';
  append_sphere(s.target_m, style.marker_m, kTargetColor, out);
  out += "],\"lines\":[";
  for (std::size_t j = 0; j < fmas.size(); ++j) {
    if (j > 0) out += ',';
    out += "{\"type\":0,\"pose\":";
    append_pose_at(control::Vec3::Zero(), out);
    out += ",\"thickness\":";
    append_json_number(style.line_m, out);
    out += ",\"scale_invariant\":false,\"points\":[";
    for (std::size_t i = 0; i < fmas[j].size(); ++i) {
      if (i > 0) out += ',';
      append_xyz(fmas[j][i].x(), fmas[j][i].y(), fmas[j][i].z(), out);
    }
    out += "],\"color\":";
    append_color(kBackboneColor, out);
    out += ",\"colors\":[],\"indices\":[]}";
  }
  out += "]}]}";
}

void append_workspace_scene(const control::ChainModel& chain, const std::vector<control::Vec3>& points_m,
                            std::uint64_t stamp_ns, std::string& out) {
  const SceneStyle style = scene_style(chain);
  out += "{\"deletions\":[],\"entities\":[";
  append_entity_head("workspace", stamp_ns, out);
  out += ",\"spheres\":[";
  const std::size_t stride =
      std::max<std::size_t>(1, (points_m.size() + kWorkspaceScenePoints - 1) / kWorkspaceScenePoints);
  for (std::size_t i = 0; i < points_m.size(); i += stride) {
    if (i > 0) out += ',';
    append_sphere(points_m[i], style.point_m, kWorkspaceColor, out);
  }
  out += "],\"lines\":[]}]}";
}

LogLevel event_level(std::string_view event, std::string_view status) {
  if (event == "fault") return LogLevel::kError;
  if (event == "estop") return LogLevel::kWarning;
  if (event == "storage")
    return status == "ok" ? LogLevel::kInfo : status == "low" ? LogLevel::kWarning : LogLevel::kError;
  if (event == "trial" || event == "tune") {
    if (status == "failed" || status == "fault" || status == "aborted") return LogLevel::kError;
    if (status == "estop") return LogLevel::kWarning;
  }
  if (event == "safety") return LogLevel::kWarning;
  return LogLevel::kInfo;
}

void append_log(LogLevel level, std::string_view message, std::uint64_t stamp_ns, std::string& out) {
  out += "{\"timestamp\":";
  append_json_time(stamp_ns, out);
  out += ",\"level\":";
  append_int(static_cast<int>(level), out);
  out += ",\"message\":";
  append_json_string(message, out);
  out += ",\"name\":\"softarm\",\"file\":\"\",\"line\":0}";
}

void append_event_log(std::string_view kind, std::string_view payload_json, std::uint64_t stamp_ns, std::string& out) {
  std::string message(kind);
  std::string status;
  const nlohmann::ordered_json payload = nlohmann::ordered_json::parse(payload_json, nullptr, false);
  if (payload.is_object()) {
    bool first = true;
    for (const auto& [key, value] : payload.items()) {
      if (key == "type" || key == "event") continue;
      if ((key == "status" || key == "state") && value.is_string()) status = value.get<std::string>();
      message += first ? ": " : " ";
      first = false;
      message += key;
      message += '=';
      message += value.is_string() ? value.get<std::string>() : value.dump();
    }
  } else if (!payload_json.empty()) {
    message += ": ";
    message += payload_json;
  }
  append_log(event_level(kind, status), message, stamp_ns, out);
}

}  // namespace softarm::server::foxglove
