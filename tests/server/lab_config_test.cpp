// lab.json: the shipped example reads, every field lands where it should, bad input names the
// field, and the JSON the emulator writes reads back to the same configuration.
#include "server/lab_config.hpp"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <chrono>
#include <filesystem>
#include <fstream>

#include "hardware/emulated_lab.hpp"
#include "tests/temp_dir.hpp"

namespace softarm::server {
namespace {

using ::testing::HasSubstr;

const std::filesystem::path kExample = std::filesystem::path(SOFTARM_SOURCE_DIR) / "docs" / "lab.example.json";

Json example() {
  std::ifstream in(kExample);
  return Json::parse(in);
}

std::string error_of(const Json& json, int fmas = 2) {
  try {
    parse_lab_config(json, fmas);
  } catch (const LabConfigError& e) {
    return e.what();
  }
  return "";
}

TEST(LabConfig, TheExampleReads) {
  const hardware::LabConfig c = read_lab_config(kExample, 2);
  EXPECT_EQ(c.tracker, hardware::TrackerKind::kNdi);
  EXPECT_EQ(c.ndi.device, "/dev/ttyUSB0");
  EXPECT_EQ(c.ndi.port_handles, (std::vector<int>{0x0A, 0x0B}));
  EXPECT_EQ(c.modbus.host, "192.168.10.20");
  ASSERT_EQ(c.modbus.channels.size(), 6u);
  // 1-based in the file, 0-based inside
  EXPECT_EQ(c.modbus.channels[4].fma, 1);
  EXPECT_EQ(c.modbus.channels[4].chamber, 1);
  EXPECT_EQ(c.modbus.channels[4].address, 4);
  EXPECT_EQ(c.modbus.channels[4].p_max_kpa, 300.0);
  // the example's rotation maps tracker +z to base -y
  EXPECT_NEAR((c.calibration.rotation * Eigen::Vector3d::UnitZ() - Eigen::Vector3d(0, -1, 0)).norm(), 0.0, 1e-12);
  EXPECT_NEAR(c.calibration.translation_m.y(), -0.12, 1e-12);
  EXPECT_NEAR(c.tracker_latency_s, 0.030, 1e-12);
  ASSERT_TRUE(c.safety);
  EXPECT_EQ(c.safety->p_max_kpa[1][2], 250.0);
  EXPECT_EQ(c.safety->fault_after_s, 0.5);
}

TEST(LabConfig, APartialSafetySectionKeepsThePresetsLimitsForTheRest) {
  Json j = example();
  j["safety"] = Json{{"slew_kpa_per_s", 1000.0}};
  hardware::SafetyLimits preset_limits;
  for (auto& fma : preset_limits.p_max_kpa) fma.fill(180.0);  // a preset with a narrower range
  const hardware::LabConfig c = parse_lab_config(j, 2, preset_limits);
  ASSERT_TRUE(c.safety);
  EXPECT_EQ(c.safety->slew_kpa_per_s, 1000.0);
  EXPECT_EQ(c.safety->p_max_kpa, preset_limits.p_max_kpa);  // not the struct's 250 kPa
  EXPECT_EQ(c.safety->hold_after_s, preset_limits.hold_after_s);
}

TEST(LabConfig, BadInputNamesTheField) {
  Json j = example();
  j["tracker"]["ndi"]["baudrate"] = 9600;
  EXPECT_THAT(error_of(j), HasSubstr("$.tracker.ndi.baudrate: unknown field"));
  j = example();
  j["tracker"]["driver"] = "optitrack";
  EXPECT_THAT(error_of(j), HasSubstr("$.tracker.driver: must be \"ndi\" or \"igtl\""));
  j = example();
  j["pressure"]["channels"][5]["chamber"] = 4;
  EXPECT_THAT(error_of(j), HasSubstr("$.pressure.channels[5].chamber: must be in [1, 3]"));
  j = example();
  j["pressure"]["channels"].erase(5);
  EXPECT_THAT(error_of(j), HasSubstr("no channel for FMA 2 chamber 3"));
  // fma-1 has one FMA: a channel for a second one is a mistake, not ignored
  EXPECT_THAT(error_of(j, 1), HasSubstr("$.pressure.channels[3].fma: must be in [1, 1]"));
  j = example();
  j["pressure"]["channels"][3]["fma"] = 1;
  EXPECT_THAT(error_of(j), HasSubstr("mapped twice"));
  j = example();
  j["tracker"]["calibration"]["rotation"] =
      Json::array({Json::array({1, 0, 0}), Json::array({0, 1, 0}), Json::array({0, 0, -1})});
  EXPECT_THAT(error_of(j), HasSubstr("must be a rotation"));
  j = example();
  j["tracker"]["ndi"]["port_handles"] = Json::array({"0A"});
  EXPECT_THAT(error_of(j), HasSubstr("names 1 tools for 2 FMAs"));
  j = example();
  j["safety"]["hold_after_s"] = 0.6;
  EXPECT_THAT(error_of(j), HasSubstr("fault_after_s must be longer than hold_after_s"));
  j = example();
  j["pressure"]["port"] = "502";
  EXPECT_THAT(error_of(j), HasSubstr("$.pressure.port: must be an integer"));
  j = example();
  j.erase("pressure");
  EXPECT_THAT(error_of(j), HasSubstr("$.pressure: missing"));
  EXPECT_THROW(read_lab_config("/nonexistent/lab.json", 2), LabConfigError);
}

// Every field of two configurations, one by one (what differs is named). Fields lab.json has no
// place for (IGTL poll, backoffs and body limit; Modbus gap value and backoffs) are compared too:
// parsing leaves them at their defaults.
void expect_same_config(const hardware::LabConfig& back, const hardware::LabConfig& c) {
  EXPECT_EQ(back.tracker, c.tracker);
  if (c.tracker == hardware::TrackerKind::kNdi) {
    EXPECT_EQ(back.ndi.device, c.ndi.device);
    EXPECT_EQ(back.ndi.baud, c.ndi.baud);
    EXPECT_EQ(back.ndi.port_handles, c.ndi.port_handles);
    EXPECT_EQ(back.ndi.tools, c.ndi.tools);
    EXPECT_EQ(back.ndi.reply_timeout, c.ndi.reply_timeout);
    EXPECT_EQ(back.ndi.slow_reply_timeout, c.ndi.slow_reply_timeout);
    EXPECT_EQ(back.ndi.baud_switch_delay, c.ndi.baud_switch_delay)
        << "ndi.baud_switch_delay is lost: `softarm emulate --write-config` drops the lab's 10 ms";
    EXPECT_EQ(back.ndi.poll_rate_hz, c.ndi.poll_rate_hz);
    EXPECT_EQ(back.ndi.soft_reset, c.ndi.soft_reset);
    EXPECT_EQ(back.ndi.max_consecutive_failures, c.ndi.max_consecutive_failures);
    EXPECT_EQ(back.ndi.recover_after, c.ndi.recover_after);
    EXPECT_EQ(back.ndi.backoff_min, c.ndi.backoff_min);
    EXPECT_EQ(back.ndi.backoff_max, c.ndi.backoff_max);
  } else {
    EXPECT_EQ(back.igtl.host, c.igtl.host);
    EXPECT_EQ(back.igtl.port, c.igtl.port);
    EXPECT_EQ(back.igtl.tools, c.igtl.tools);
    EXPECT_EQ(back.igtl.staleness, c.igtl.staleness);
    EXPECT_EQ(back.igtl.connect_timeout, c.igtl.connect_timeout);
    EXPECT_EQ(back.igtl.idle_timeout, c.igtl.idle_timeout);
    EXPECT_EQ(back.igtl.poll, c.igtl.poll);
    EXPECT_EQ(back.igtl.backoff_min, c.igtl.backoff_min);
    EXPECT_EQ(back.igtl.backoff_max, c.igtl.backoff_max);
    EXPECT_EQ(back.igtl.max_body_bytes, c.igtl.max_body_bytes);
  }
  EXPECT_EQ(back.modbus.host, c.modbus.host);
  EXPECT_EQ(back.modbus.port, c.modbus.port);
  EXPECT_EQ(back.modbus.unit_id, c.modbus.unit_id);
  EXPECT_EQ(back.modbus.gap_value, c.modbus.gap_value);
  EXPECT_EQ(back.modbus.write_period, c.modbus.write_period);
  EXPECT_EQ(back.modbus.response_timeout, c.modbus.response_timeout);
  EXPECT_EQ(back.modbus.readback, c.modbus.readback);
  EXPECT_EQ(back.modbus.readback_base, c.modbus.readback_base);
  EXPECT_EQ(back.modbus.watchdog, c.modbus.watchdog);
  EXPECT_EQ(back.modbus.backoff_min, c.modbus.backoff_min);
  EXPECT_EQ(back.modbus.backoff_max, c.modbus.backoff_max);
  EXPECT_EQ(back.modbus.fault_after, c.modbus.fault_after);
  ASSERT_EQ(back.modbus.module_watchdog.has_value(), c.modbus.module_watchdog.has_value());
  if (c.modbus.module_watchdog) {
    EXPECT_EQ(back.modbus.module_watchdog->timeout_register, c.modbus.module_watchdog->timeout_register);
    EXPECT_EQ(back.modbus.module_watchdog->timeout, c.modbus.module_watchdog->timeout);
    EXPECT_EQ(back.modbus.module_watchdog->timeout_unit_ms, c.modbus.module_watchdog->timeout_unit_ms);
    EXPECT_EQ(back.modbus.module_watchdog->safe_values_register, c.modbus.module_watchdog->safe_values_register);
  }
  ASSERT_EQ(back.modbus.channels.size(), c.modbus.channels.size());
  for (std::size_t i = 0; i < c.modbus.channels.size(); ++i) {
    const hardware::ModbusChannel& got = back.modbus.channels[i];
    const hardware::ModbusChannel& want = c.modbus.channels[i];
    EXPECT_EQ(got.fma, want.fma) << "channel " << i;
    EXPECT_EQ(got.chamber, want.chamber) << "channel " << i;
    EXPECT_EQ(got.address, want.address) << "channel " << i;
    EXPECT_EQ(got.raw_min, want.raw_min) << "channel " << i;
    EXPECT_EQ(got.raw_max, want.raw_max) << "channel " << i;
    EXPECT_EQ(got.p_min_kpa, want.p_min_kpa) << "channel " << i;
    EXPECT_EQ(got.p_max_kpa, want.p_max_kpa) << "channel " << i;
  }
  // Doubles are written with every digit; a quaternion read back is renormalised (last bits).
  EXPECT_EQ(back.calibration.rotation, c.calibration.rotation);
  EXPECT_EQ(back.calibration.translation_m, c.calibration.translation_m);
  for (std::size_t i = 0; i < c.calibration.tool_to_tip.size(); ++i)
    EXPECT_LT((back.calibration.tool_to_tip[i].coeffs() - c.calibration.tool_to_tip[i].coeffs()).norm(), 1e-15)
        << "tool_to_tip[" << i << "]";
  EXPECT_DOUBLE_EQ(back.tracker_latency_s, c.tracker_latency_s);  // written in ms
  ASSERT_EQ(back.safety.has_value(), c.safety.has_value());
  if (c.safety) {
    EXPECT_EQ(back.safety->p_max_kpa, c.safety->p_max_kpa);
    EXPECT_EQ(back.safety->slew_kpa_per_s, c.safety->slew_kpa_per_s);
    EXPECT_EQ(back.safety->hold_after_s, c.safety->hold_after_s);
    EXPECT_EQ(back.safety->fault_after_s, c.safety->fault_after_s);
  }
}

// A configuration whose every lab.json field differs from its default (and from the example's).
hardware::LabConfig unusual_config(hardware::TrackerKind tracker) {
  using namespace std::chrono_literals;
  hardware::LabConfig c;
  c.tracker = tracker;
  if (tracker == hardware::TrackerKind::kNdi) {
    c.ndi.device = "/dev/ttyACM3";
    c.ndi.baud = 921600;
    c.ndi.port_handles = {0x0C, 0x0A};
    c.ndi.tools = 3;
    c.ndi.reply_timeout = 321ms;
    c.ndi.slow_reply_timeout = 4321ms;
    c.ndi.baud_switch_delay = 7ms;
    c.ndi.poll_rate_hz = 20.5;
    c.ndi.soft_reset = true;
    c.ndi.max_consecutive_failures = 33;
    c.ndi.recover_after = 1234ms;
  } else {
    c.igtl.host = "plus.lab.local";
    c.igtl.port = 18945;
    c.igtl.tools = {"StylusToTracker", "Tip2ToTracker", "Spare"};
    c.igtl.staleness = 150ms;
    c.igtl.connect_timeout = 1500ms;
    c.igtl.idle_timeout = 2500ms;
  }
  c.modbus.host = "10.0.0.7";
  c.modbus.port = 1502;
  c.modbus.unit_id = 9;
  c.modbus.write_period = 20ms;
  c.modbus.response_timeout = 75ms;
  c.modbus.readback = hardware::ReadbackRegisters::kInput;
  c.modbus.readback_base = 0x300;
  c.modbus.watchdog = 350ms;
  c.modbus.fault_after = 321ms;
  c.modbus.module_watchdog = hardware::ModbusModuleWatchdog{
      .timeout_register = 0x2001, .timeout = 450ms, .timeout_unit_ms = 50, .safe_values_register = 0x2100};
  for (int k = 0; k < 6; ++k)
    c.modbus.channels.push_back(hardware::ModbusChannel{.fma = 1 - k / 3,
                                                        .chamber = 2 - k % 3,
                                                        .address = 20 + 2 * k,
                                                        .raw_min = 4000 - k,
                                                        .raw_max = 800 + k,
                                                        .p_min_kpa = 0.5 * k,
                                                        .p_max_kpa = 200.0 + 10.0 / 3.0 * k});
  c.calibration.rotation = Eigen::AngleAxisd(0.7, Eigen::Vector3d(1.0, -2.0, 0.5).normalized()).toRotationMatrix();
  c.calibration.translation_m = Eigen::Vector3d(0.12, -0.05, 1.0 / 3.0);
  for (int i = 0; i < hardware::kMaxTools; ++i)
    c.calibration.tool_to_tip[i] =
        Eigen::Quaterniond(Eigen::AngleAxisd(0.3 + 0.4 * i, Eigen::Vector3d(i, 1.0, -2.0).normalized()));
  c.tracker_latency_s = 0.0123;
  hardware::SafetyLimits safety;
  safety.p_max_kpa = {{{210.0, 220.0, 230.0}, {240.0, 250.5, 199.25}}};
  safety.slew_kpa_per_s = 4321.5;
  safety.hold_after_s = 0.08;
  safety.fault_after_s = 0.45;
  c.safety = safety;
  return c;
}

// Found by the lab_config fuzz target: a channel whose range had one end left at its default
// (p_min_kpa 300 with the default p_max_kpa 100), or registers the driver cannot write in one
// request, passed lab.json's checks and failed only when the server started the driver, with a
// message counting FMAs and chambers from 0.
TEST(LabConfig, TheDriversChecksNameTheField) {
  Json j = example();
  j["pressure"]["channels"][3].erase("p_max_kpa");
  j["pressure"]["channels"][3]["p_min_kpa"] = 300;
  EXPECT_THAT(error_of(j), HasSubstr("$.pressure.channels[3]: p_max_kpa (100.0) must exceed p_min_kpa (300.0)"));
  j = example();
  j["pressure"]["channels"][0].erase("raw_max");
  j["pressure"]["channels"][0]["raw_min"] = 4095;
  EXPECT_THAT(error_of(j), HasSubstr("$.pressure.channels[0]: raw_min and raw_max must differ (both 4095)"));
  j = example();
  j["pressure"]["channels"][5]["address"] = 1;
  EXPECT_THAT(error_of(j), HasSubstr("$.pressure: modbus: register 1 is used twice"));
  j = example();
  j["pressure"]["channels"][5]["address"] = 200;
  EXPECT_THAT(error_of(j), HasSubstr("$.pressure: modbus: registers 0..200 exceed one write request"));
}

// Found by the lab_config fuzz target: a number beyond double (1e999) made the JSON parser throw
// its out_of_range, which escaped as a bare nlohmann exception without the file's name.
TEST(LabConfig, AFileThatIsNotJsonNamesTheFile) {
  const testing::TempDir dir("softarm-lab");
  for (const char* text :
       {R"({"tracker": {"driver": "ndi",)", R"({"tracker": {"ndi": {"reply_timeout_ms": 1e999}}})"}) {
    SCOPED_TRACE(text);
    const std::filesystem::path path = dir.file("lab.json");
    std::ofstream(path) << text;
    try {
      read_lab_config(path, 2);
      ADD_FAILURE() << "accepted";
    } catch (const LabConfigError& e) {
      EXPECT_THAT(e.what(), HasSubstr(path.string() + " is not valid JSON"));
    }
  }
}

TEST(LabConfig, WrittenJsonReadsBackTheSame) {
  for (const hardware::TrackerKind tracker : {hardware::TrackerKind::kNdi, hardware::TrackerKind::kIgtl}) {
    SCOPED_TRACE(tracker == hardware::TrackerKind::kNdi ? "ndi" : "igtl");
    const hardware::LabConfig c = unusual_config(tracker);
    expect_same_config(parse_lab_config(lab_config_json(c), 2), c);
  }
  // The shipped example, and a configuration without safety limits (the preset's, then).
  const hardware::LabConfig example_config = read_lab_config(kExample, 2);
  expect_same_config(parse_lab_config(lab_config_json(example_config), 2), example_config);
  hardware::LabConfig no_safety = unusual_config(hardware::TrackerKind::kIgtl);
  no_safety.safety.reset();
  no_safety.modbus.module_watchdog->safe_values_register = -1;  // the module's own safe values
  expect_same_config(parse_lab_config(lab_config_json(no_safety), 2), no_safety);
  hardware::LabConfig no_watchdog = unusual_config(hardware::TrackerKind::kNdi);
  no_watchdog.modbus.module_watchdog.reset();
  expect_same_config(parse_lab_config(lab_config_json(no_watchdog), 2), no_watchdog);
}

// What `softarm emulate --write-config` writes (lab_config_json of the emulated lab's config,
// the module watchdog included) is what `serve` reads.
TEST(LabConfig, TheEmulatedLabsConfigReadsBackTheSame) {
  for (const hardware::TrackerKind tracker : {hardware::TrackerKind::kNdi, hardware::TrackerKind::kIgtl}) {
    SCOPED_TRACE(tracker == hardware::TrackerKind::kNdi ? "ndi" : "igtl");
    hardware::EmulatedLab lab(hardware::EmulatedLabOptions{.preset = "fma-2", .tracker = tracker});
    lab.start();
    const hardware::LabConfig c = lab.lab_config();
    ASSERT_TRUE(c.modbus.module_watchdog);
    EXPECT_EQ(c.modbus.module_watchdog->timeout_register, hardware::EmulatedLab::kWatchdogRegister);
    expect_same_config(parse_lab_config(lab_config_json(c), 2), c);
  }
}

TEST(LabConfig, TheNewFieldsHaveTheirDefaultsAndLimits) {
  const hardware::LabConfig c = read_lab_config(kExample, 2);
  EXPECT_EQ(c.ndi.recover_after, std::chrono::milliseconds(1000));
  EXPECT_EQ(c.modbus.fault_after, std::chrono::milliseconds(250));
  ASSERT_TRUE(c.modbus.module_watchdog);  // the example configures one
  Json j = example();
  j["pressure"].erase("module_watchdog");
  j["pressure"].erase("fault_after_ms");
  j["tracker"]["ndi"].erase("recover_after_ms");
  const hardware::LabConfig d = parse_lab_config(j, 2);
  EXPECT_FALSE(d.modbus.module_watchdog);
  EXPECT_EQ(d.modbus.fault_after, hardware::ModbusConfig{}.fault_after);
  EXPECT_EQ(d.ndi.recover_after, hardware::NdiConfig{}.recover_after);
  j["pressure"]["module_watchdog"] = Json{{"timeout_register", 4096}};
  const hardware::LabConfig e = parse_lab_config(j, 2);
  ASSERT_TRUE(e.modbus.module_watchdog);
  EXPECT_EQ(e.modbus.module_watchdog->timeout, std::chrono::milliseconds(200));
  EXPECT_EQ(e.modbus.module_watchdog->timeout_unit_ms, 1);
  EXPECT_EQ(e.modbus.module_watchdog->safe_values_register, -1);

  j = example();
  j["pressure"]["fault_after_ms"] = 600;  // SPEC §8's 0.5 s
  EXPECT_THAT(error_of(j), HasSubstr("$.pressure.fault_after_ms: must be in [10, 500]"));
  j["pressure"]["fault_after_ms"] = 50;  // the example's response timeout
  EXPECT_THAT(error_of(j), HasSubstr("$.pressure.fault_after_ms: must be longer than response_timeout_ms"));
  j = example();
  j["pressure"]["module_watchdog"].erase("timeout_register");
  EXPECT_THAT(error_of(j), HasSubstr("$.pressure.module_watchdog.timeout_register: missing"));
  j = example();
  j["pressure"]["module_watchdog"]["timeout_ms"] = 15;
  EXPECT_THAT(error_of(j), HasSubstr("$.pressure.module_watchdog.timeout_ms: must be in [20, 10000]"));
  j["pressure"]["module_watchdog"]["timeout_ms"] = 20;  // write period 10 ms
  EXPECT_THAT(error_of(j),
              HasSubstr("$.pressure.module_watchdog.timeout_ms: must be longer than twice write_period_ms"));
  j = example();
  j["pressure"]["module_watchdog"]["enable"] = true;
  EXPECT_THAT(error_of(j), HasSubstr("$.pressure.module_watchdog.enable: unknown field"));
  j = example();
  j["tracker"]["ndi"]["recover_after_ms"] = 5;
  EXPECT_THAT(error_of(j), HasSubstr("$.tracker.ndi.recover_after_ms: must be in [10, 60000]"));
}

}  // namespace
}  // namespace softarm::server
