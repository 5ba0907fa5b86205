#include "server/lab_config.hpp"

#include <cmath>
#include <fstream>
#include <initializer_list>
#include <set>
#include <sstream>

#include "hardware/ndi_protocol.hpp"

namespace softarm::server {
namespace {

using hardware::LabConfig;

[[noreturn]] void fail(const std::string& path, const std::string& what) {
  throw LabConfigError("lab config: " + path + ": " + what);
}

void check_fields(const Json& object, const std::string& path, std::initializer_list<const char*> allowed) {
  if (!object.is_object()) fail(path, "must be an object");
  for (const auto& [key, value] : object.items()) {
    bool known = false;
    for (const char* a : allowed) known |= key == a;
    if (!known) {
      std::string list;
      for (const char* a : allowed) list += (list.empty() ? "" : ", ") + std::string(a);
      fail(path + "." + key, "unknown field (known: " + list + ")");
    }
  }
}

const Json* field(const Json& object, const char* name) {
  const auto it = object.find(name);
  return it == object.end() ? nullptr : &*it;
}

const Json& required(const Json& object, const std::string& path, const char* name) {
  const Json* f = field(object, name);
  if (f == nullptr) fail(path + "." + name, "missing");
  return *f;
}

double number(const Json& v, const std::string& path, double lo, double hi) {
  if (!v.is_number()) fail(path, "must be a number");
  const double x = v.get<double>();
  if (!std::isfinite(x) || x < lo || x > hi)
    fail(path, "must be in [" + Json(lo).dump() + ", " + Json(hi).dump() + "], not " + v.dump());
  return x;
}

int integer(const Json& v, const std::string& path, int lo, int hi) {
  if (!v.is_number_integer()) fail(path, "must be an integer");
  const auto x = v.get<std::int64_t>();
  if (x < lo || x > hi)
    fail(path, "must be in [" + std::to_string(lo) + ", " + std::to_string(hi) + "], not " + v.dump());
  return static_cast<int>(x);
}

std::string text(const Json& v, const std::string& path) {
  if (!v.is_string() || v.get<std::string>().empty()) fail(path, "must be a non-empty string");
  return v.get<std::string>();
}

bool boolean(const Json& v, const std::string& path) {
  if (!v.is_boolean()) fail(path, "must be true or false");
  return v.get<bool>();
}

std::chrono::milliseconds ms(const Json& v, const std::string& path, int lo = 1, int hi = 60000) {
  return std::chrono::milliseconds(integer(v, path, lo, hi));
}

template <typename F>
void optional(const Json& object, const std::string& path, const char* name, F&& read) {
  if (const Json* f = field(object, name)) read(*f, path + "." + name);
}

Eigen::Vector3d vec3(const Json& v, const std::string& path, double bound) {
  if (!v.is_array() || v.size() != 3) fail(path, "must be [x, y, z]");
  return {number(v[0], path + "[0]", -bound, bound), number(v[1], path + "[1]", -bound, bound),
          number(v[2], path + "[2]", -bound, bound)};
}

void read_ndi(const Json& j, const std::string& path, hardware::NdiConfig& ndi) {
  check_fields(j, path,
               {"device", "baud", "port_handles", "tools", "reply_timeout_ms", "slow_reply_timeout_ms",
                "baud_switch_delay_ms", "poll_rate_hz", "soft_reset", "max_consecutive_failures", "recover_after_ms"});
  ndi.device = text(required(j, path, "device"), path + ".device");
  optional(j, path, "baud", [&](const Json& v, const std::string& p) {
    const int baud = integer(v, p, 9600, 921600);
    if (hardware::ndi::comm_params(static_cast<unsigned>(baud)) == nullptr) fail(p, "must be 115200 or 921600");
    ndi.baud = static_cast<unsigned>(baud);
  });
  optional(j, path, "port_handles", [&](const Json& v, const std::string& p) {
    if (!v.is_array()) fail(p, "must be a list of port handles (\"0A\" or 10)");
    ndi.port_handles.clear();
    for (std::size_t i = 0; i < v.size(); ++i) {
      const std::string pi = p + "[" + std::to_string(i) + "]";
      if (v[i].is_string()) {
        const std::string h = v[i].get<std::string>();
        std::uint32_t value = 0;
        if (h.size() != 2 || !hardware::ndi::parse_hex(h, value)) fail(pi, "must be two hex digits, e.g. \"0A\"");
        ndi.port_handles.push_back(static_cast<int>(value));
      } else {
        ndi.port_handles.push_back(integer(v[i], pi, 1, 255));
      }
    }
  });
  optional(j, path, "tools",
           [&](const Json& v, const std::string& p) { ndi.tools = integer(v, p, 0, hardware::kMaxTools); });
  optional(j, path, "reply_timeout_ms", [&](const Json& v, const std::string& p) { ndi.reply_timeout = ms(v, p); });
  optional(j, path, "slow_reply_timeout_ms",
           [&](const Json& v, const std::string& p) { ndi.slow_reply_timeout = ms(v, p); });
  optional(j, path, "baud_switch_delay_ms",
           [&](const Json& v, const std::string& p) { ndi.baud_switch_delay = ms(v, p, 0, 5000); });
  optional(j, path, "poll_rate_hz",
           [&](const Json& v, const std::string& p) { ndi.poll_rate_hz = number(v, p, 1.0, 100.0); });
  optional(j, path, "soft_reset", [&](const Json& v, const std::string& p) { ndi.soft_reset = boolean(v, p); });
  optional(j, path, "max_consecutive_failures",
           [&](const Json& v, const std::string& p) { ndi.max_consecutive_failures = integer(v, p, 1, 10000); });
  optional(j, path, "recover_after_ms",
           [&](const Json& v, const std::string& p) { ndi.recover_after = ms(v, p, 10, 60000); });
}

void read_igtl(const Json& j, const std::string& path, hardware::IgtlConfig& igtl) {
  check_fields(j, path, {"host", "port", "tools", "staleness_ms", "connect_timeout_ms", "idle_timeout_ms"});
  optional(j, path, "host", [&](const Json& v, const std::string& p) { igtl.host = text(v, p); });
  optional(j, path, "port", [&](const Json& v, const std::string& p) { igtl.port = integer(v, p, 1, 65535); });
  const Json& tools = required(j, path, "tools");
  if (!tools.is_array() || tools.empty()) fail(path + ".tools", "must be a list of transform names, one per FMA");
  igtl.tools.clear();
  for (std::size_t i = 0; i < tools.size(); ++i)
    igtl.tools.push_back(text(tools[i], path + ".tools[" + std::to_string(i) + "]"));
  optional(j, path, "staleness_ms", [&](const Json& v, const std::string& p) { igtl.staleness = ms(v, p); });
  optional(j, path, "connect_timeout_ms",
           [&](const Json& v, const std::string& p) { igtl.connect_timeout = ms(v, p); });
  optional(j, path, "idle_timeout_ms", [&](const Json& v, const std::string& p) { igtl.idle_timeout = ms(v, p); });
}

void read_calibration(const Json& j, const std::string& path, hardware::Calibration& c) {
  check_fields(j, path, {"rotation", "translation_m", "tool_to_tip"});
  optional(j, path, "rotation", [&](const Json& v, const std::string& p) {
    if (!v.is_array() || v.size() != 3) fail(p, "must be 3 rows of 3 numbers");
    for (int r = 0; r < 3; ++r)
      c.rotation.row(r) = vec3(v[r], p + "[" + std::to_string(r) + "]", 1.0 + 1e-9).transpose();
    const double error = (c.rotation * c.rotation.transpose() - Eigen::Matrix3d::Identity()).norm();
    if (error > 1e-6 || c.rotation.determinant() < 0.0) fail(p, "must be a rotation (orthonormal, determinant +1)");
  });
  optional(j, path, "translation_m", [&](const Json& v, const std::string& p) { c.translation_m = vec3(v, p, 10.0); });
  optional(j, path, "tool_to_tip", [&](const Json& v, const std::string& p) {
    if (!v.is_array() || v.size() > hardware::kMaxTools)
      fail(p, "must be a list of quaternions [w, x, y, z], one per tool");
    for (std::size_t i = 0; i < v.size(); ++i) {
      const std::string pi = p + "[" + std::to_string(i) + "]";
      if (!v[i].is_array() || v[i].size() != 4) fail(pi, "must be a quaternion [w, x, y, z]");
      Eigen::Quaterniond q(number(v[i][0], pi, -1, 1), number(v[i][1], pi, -1, 1), number(v[i][2], pi, -1, 1),
                           number(v[i][3], pi, -1, 1));
      if (std::abs(q.norm() - 1.0) > 1e-3) fail(pi, "must be a unit quaternion");
      c.tool_to_tip[i] = q.normalized();
    }
  });
}

void read_modbus(const Json& j, const std::string& path, int fmas, hardware::ModbusConfig& m) {
  check_fields(j, path,
               {"driver", "host", "port", "unit_id", "channels", "write_period_ms", "response_timeout_ms",
                "watchdog_ms", "readback", "readback_base", "fault_after_ms", "module_watchdog"});
  if (const Json* d = field(j, "driver"); d != nullptr && text(*d, path + ".driver") != "modbus")
    fail(path + ".driver", "must be \"modbus\" (the only pressure driver)");
  m.host = text(required(j, path, "host"), path + ".host");
  optional(j, path, "port", [&](const Json& v, const std::string& p) { m.port = integer(v, p, 1, 65535); });
  optional(j, path, "unit_id", [&](const Json& v, const std::string& p) { m.unit_id = integer(v, p, 0, 255); });
  optional(j, path, "write_period_ms",
           [&](const Json& v, const std::string& p) { m.write_period = ms(v, p, 1, 1000); });
  optional(j, path, "response_timeout_ms",
           [&](const Json& v, const std::string& p) { m.response_timeout = ms(v, p, 1, 10000); });
  optional(j, path, "watchdog_ms", [&](const Json& v, const std::string& p) { m.watchdog = ms(v, p, 10, 10000); });
  optional(j, path, "readback", [&](const Json& v, const std::string& p) {
    const std::string r = text(v, p);
    if (r == "none")
      m.readback = hardware::ReadbackRegisters::kNone;
    else if (r == "holding")
      m.readback = hardware::ReadbackRegisters::kHolding;
    else if (r == "input")
      m.readback = hardware::ReadbackRegisters::kInput;
    else
      fail(p, "must be \"none\", \"holding\" or \"input\"");
  });
  optional(j, path, "readback_base",
           [&](const Json& v, const std::string& p) { m.readback_base = integer(v, p, 0, 65535); });
  // SPEC §8: an actuator error vents and faults within 0.5 s, so no window may be longer.
  optional(j, path, "fault_after_ms", [&](const Json& v, const std::string& p) { m.fault_after = ms(v, p, 10, 500); });
  if (!(m.fault_after > m.response_timeout) || !(m.fault_after > m.write_period))
    fail(path + ".fault_after_ms", "must be longer than response_timeout_ms and write_period_ms (" +
                                       std::to_string(m.fault_after.count()) +
                                       " ms is not): one late reply is no fault");
  optional(j, path, "module_watchdog", [&](const Json& v, const std::string& p) {
    check_fields(v, p, {"timeout_register", "timeout_ms", "timeout_unit_ms", "safe_values_register"});
    hardware::ModbusModuleWatchdog w;
    w.timeout_register = integer(required(v, p, "timeout_register"), p + ".timeout_register", 0, 65535);
    optional(v, p, "timeout_ms", [&](const Json& x, const std::string& q) { w.timeout = ms(x, q, 20, 10000); });
    optional(v, p, "timeout_unit_ms",
             [&](const Json& x, const std::string& q) { w.timeout_unit_ms = integer(x, q, 1, 60000); });
    optional(v, p, "safe_values_register",
             [&](const Json& x, const std::string& q) { w.safe_values_register = integer(x, q, 0, 65535); });
    if (!(w.timeout > 2 * m.write_period)) fail(p + ".timeout_ms", "must be longer than twice write_period_ms");
    if (hardware::watchdog_count(w) > 65535)
      fail(p + ".timeout_ms", "does not fit the register in timeout_unit_ms units");
    m.module_watchdog = w;
  });
  const Json& channels = required(j, path, "channels");
  if (!channels.is_array()) fail(path + ".channels", "must be a list");
  m.channels.clear();
  std::set<std::pair<int, int>> seen;
  for (std::size_t i = 0; i < channels.size(); ++i) {
    const std::string p = path + ".channels[" + std::to_string(i) + "]";
    const Json& c = channels[i];
    check_fields(c, p, {"fma", "chamber", "address", "raw_min", "raw_max", "p_min_kpa", "p_max_kpa"});
    hardware::ModbusChannel ch;
    ch.fma = integer(required(c, p, "fma"), p + ".fma", 1, fmas) - 1;
    ch.chamber = integer(required(c, p, "chamber"), p + ".chamber", 1, control::kChambers) - 1;
    ch.address = integer(required(c, p, "address"), p + ".address", 0, 65535);
    optional(c, p, "raw_min", [&](const Json& v, const std::string& q) { ch.raw_min = integer(v, q, 0, 65535); });
    optional(c, p, "raw_max", [&](const Json& v, const std::string& q) { ch.raw_max = integer(v, q, 0, 65535); });
    optional(c, p, "p_min_kpa", [&](const Json& v, const std::string& q) { ch.p_min_kpa = number(v, q, 0.0, 1e4); });
    optional(c, p, "p_max_kpa", [&](const Json& v, const std::string& q) { ch.p_max_kpa = number(v, q, 0.0, 1e4); });
    // Also when one end of a range is left at its default.
    if (ch.raw_min == ch.raw_max) fail(p, "raw_min and raw_max must differ (both " + std::to_string(ch.raw_min) + ")");
    if (!(ch.p_max_kpa > ch.p_min_kpa)) {
      fail(p,
           "p_max_kpa (" + Json(ch.p_max_kpa).dump() + ") must exceed p_min_kpa (" + Json(ch.p_min_kpa).dump() + ")");
    }
    if (!seen.insert({ch.fma, ch.chamber}).second)
      fail(p, "FMA " + std::to_string(ch.fma + 1) + " chamber " + std::to_string(ch.chamber + 1) + " is mapped twice");
    m.channels.push_back(ch);
  }
  for (int f = 0; f < fmas; ++f)
    for (int k = 0; k < control::kChambers; ++k)
      if (!seen.count({f, k}))
        fail(path + ".channels", "no channel for FMA " + std::to_string(f + 1) + " chamber " + std::to_string(k + 1));
  // The driver's checks of the whole layout (registers used twice, a span beyond one write
  // request, read-back out of range), named here rather than when the server starts it.
  try {
    const hardware::ModbusOutput check(m);
  } catch (const hardware::DeviceError& e) {
    fail(path, e.what());
  }
}

void read_safety(const Json& j, const std::string& path, hardware::SafetyLimits& s) {
  check_fields(j, path, {"p_max_kpa", "slew_kpa_per_s", "hold_after_s", "fault_after_s"});
  optional(j, path, "p_max_kpa", [&](const Json& v, const std::string& p) {
    if (v.is_number()) {
      const double p_max = number(v, p, 1.0, 1e4);
      for (auto& fma : s.p_max_kpa) fma.fill(p_max);
      return;
    }
    if (!v.is_array() || v.empty() || v.size() > control::kMaxFmas)
      fail(p, "must be a number or one [p1, p2, p3] per FMA");
    for (std::size_t f = 0; f < v.size(); ++f) {
      const std::string pf = p + "[" + std::to_string(f) + "]";
      if (!v[f].is_array() || v[f].size() != control::kChambers) fail(pf, "must be [p1, p2, p3] in kPa");
      for (int k = 0; k < control::kChambers; ++k) s.p_max_kpa[f][k] = number(v[f][k], pf, 1.0, 1e4);
    }
  });
  optional(j, path, "slew_kpa_per_s",
           [&](const Json& v, const std::string& p) { s.slew_kpa_per_s = number(v, p, 1.0, 1e6); });
  optional(j, path, "hold_after_s",
           [&](const Json& v, const std::string& p) { s.hold_after_s = number(v, p, 0.005, 10.0); });
  optional(j, path, "fault_after_s",
           [&](const Json& v, const std::string& p) { s.fault_after_s = number(v, p, 0.01, 60.0); });
  if (!(s.fault_after_s > s.hold_after_s)) fail(path, "fault_after_s must be longer than hold_after_s");
}

}  // namespace

LabConfig parse_lab_config(const Json& json, int fmas, const hardware::SafetyLimits& safety) {
  LabConfig config;
  check_fields(json, "$", {"tracker", "pressure", "safety", "comment"});
  const Json& tracker = required(json, "$", "tracker");
  check_fields(tracker, "$.tracker", {"driver", "ndi", "igtl", "calibration", "latency_ms"});
  optional(tracker, "$.tracker", "latency_ms",
           [&](const Json& v, const std::string& p) { config.tracker_latency_s = number(v, p, 0.0, 200.0) / 1000.0; });
  const std::string driver = text(required(tracker, "$.tracker", "driver"), "$.tracker.driver");
  if (driver == "ndi") {
    config.tracker = hardware::TrackerKind::kNdi;
    read_ndi(required(tracker, "$.tracker", "ndi"), "$.tracker.ndi", config.ndi);
    const int tools =
        !config.ndi.port_handles.empty() ? static_cast<int>(config.ndi.port_handles.size()) : config.ndi.tools;
    if (tools != 0 && tools < fmas)
      fail("$.tracker.ndi", "names " + std::to_string(tools) + " tools for " + std::to_string(fmas) + " FMAs");
    if (config.ndi.tools == 0 && config.ndi.port_handles.empty()) config.ndi.tools = fmas;
  } else if (driver == "igtl") {
    config.tracker = hardware::TrackerKind::kIgtl;
    read_igtl(required(tracker, "$.tracker", "igtl"), "$.tracker.igtl", config.igtl);
    if (static_cast<int>(config.igtl.tools.size()) < fmas)
      fail("$.tracker.igtl.tools", "needs one transform name per FMA (" + std::to_string(fmas) + ")");
  } else {
    fail("$.tracker.driver", "must be \"ndi\" or \"igtl\", not \"" + driver + "\"");
  }
  optional(tracker, "$.tracker", "calibration",
           [&](const Json& v, const std::string& p) { read_calibration(v, p, config.calibration); });
  read_modbus(required(json, "$", "pressure"), "$.pressure", fmas, config.modbus);
  optional(json, "$", "safety", [&](const Json& v, const std::string& p) {
    hardware::SafetyLimits limits = safety;
    read_safety(v, p, limits);
    config.safety = limits;
  });
  return config;
}

LabConfig read_lab_config(const std::filesystem::path& path, int fmas, const hardware::SafetyLimits& safety) {
  std::ifstream in(path);
  if (!in) throw LabConfigError("lab config: cannot read " + path.string());
  std::stringstream text_stream;
  text_stream << in.rdbuf();
  Json json;
  try {
    json = Json::parse(text_stream.str());
  } catch (const Json::exception& e) {  // parse_error, and out_of_range for a number like 1e999
    throw LabConfigError("lab config: " + path.string() + " is not valid JSON: " + e.what());
  }
  return parse_lab_config(json, fmas, safety);
}

Json lab_config_json(const LabConfig& c) {
  Json tracker = Json::object();
  if (c.tracker == hardware::TrackerKind::kNdi) {
    Json handles = Json::array();
    for (const int h : c.ndi.port_handles) handles.push_back(h);
    tracker["driver"] = "ndi";
    tracker["ndi"] = Json{{"device", c.ndi.device},
                          {"baud", c.ndi.baud},
                          {"port_handles", handles},
                          {"tools", c.ndi.tools},
                          {"reply_timeout_ms", c.ndi.reply_timeout.count()},
                          {"slow_reply_timeout_ms", c.ndi.slow_reply_timeout.count()},
                          {"baud_switch_delay_ms", c.ndi.baud_switch_delay.count()},
                          {"poll_rate_hz", c.ndi.poll_rate_hz},
                          {"soft_reset", c.ndi.soft_reset},
                          {"max_consecutive_failures", c.ndi.max_consecutive_failures},
                          {"recover_after_ms", c.ndi.recover_after.count()}};
  } else {
    tracker["driver"] = "igtl";
    tracker["igtl"] = Json{{"host", c.igtl.host},
                           {"port", c.igtl.port},
                           {"tools", c.igtl.tools},
                           {"staleness_ms", c.igtl.staleness.count()},
                           {"connect_timeout_ms", c.igtl.connect_timeout.count()},
                           {"idle_timeout_ms", c.igtl.idle_timeout.count()}};
  }
  Json rotation = Json::array();
  for (int r = 0; r < 3; ++r)
    rotation.push_back(
        Json::array({c.calibration.rotation(r, 0), c.calibration.rotation(r, 1), c.calibration.rotation(r, 2)}));
  Json tool_to_tip = Json::array();
  for (const auto& q : c.calibration.tool_to_tip) tool_to_tip.push_back(Json::array({q.w(), q.x(), q.y(), q.z()}));
  const Eigen::Vector3d& t = c.calibration.translation_m;
  tracker["latency_ms"] = c.tracker_latency_s * 1000.0;
  tracker["calibration"] =
      Json{{"rotation", rotation}, {"translation_m", Json::array({t.x(), t.y(), t.z()})}, {"tool_to_tip", tool_to_tip}};
  Json channels = Json::array();
  for (const auto& ch : c.modbus.channels)
    channels.push_back(Json{{"fma", ch.fma + 1},
                            {"chamber", ch.chamber + 1},
                            {"address", ch.address},
                            {"raw_min", ch.raw_min},
                            {"raw_max", ch.raw_max},
                            {"p_min_kpa", ch.p_min_kpa},
                            {"p_max_kpa", ch.p_max_kpa}});
  const char* readback = c.modbus.readback == hardware::ReadbackRegisters::kHolding ? "holding"
                         : c.modbus.readback == hardware::ReadbackRegisters::kInput ? "input"
                                                                                    : "none";
  Json out{{"tracker", tracker},
           {"pressure", Json{{"driver", "modbus"},
                             {"host", c.modbus.host},
                             {"port", c.modbus.port},
                             {"unit_id", c.modbus.unit_id},
                             {"channels", channels},
                             {"write_period_ms", c.modbus.write_period.count()},
                             {"response_timeout_ms", c.modbus.response_timeout.count()},
                             {"watchdog_ms", c.modbus.watchdog.count()},
                             {"readback", readback},
                             {"readback_base", c.modbus.readback_base},
                             {"fault_after_ms", c.modbus.fault_after.count()}}}};
  if (const auto& w = c.modbus.module_watchdog) {
    Json watchdog{{"timeout_register", w->timeout_register},
                  {"timeout_ms", w->timeout.count()},
                  {"timeout_unit_ms", w->timeout_unit_ms}};
    if (w->safe_values_register >= 0) watchdog["safe_values_register"] = w->safe_values_register;
    out["pressure"]["module_watchdog"] = watchdog;
  }
  if (c.safety) {
    Json p_max = Json::array();
    for (const auto& fma : c.safety->p_max_kpa) p_max.push_back(Json::array({fma[0], fma[1], fma[2]}));
    out["safety"] = Json{{"p_max_kpa", p_max},
                         {"slew_kpa_per_s", c.safety->slew_kpa_per_s},
                         {"hold_after_s", c.safety->hold_after_s},
                         {"fault_after_s", c.safety->fault_after_s}};
  }
  return out;
}

}  // namespace softarm::server
