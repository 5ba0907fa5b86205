// lab.json: the shipped example reads, every field lands where it should, bad input names the
// field, and the JSON the emulator writes reads back to the same configuration.
#include "server/lab_config.hpp"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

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
  j["tracker"]["calibration"]["rotation"] = Json::array({Json::array({1, 0, 0}), Json::array({0, 1, 0}), Json::array({0, 0, -1})});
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

TEST(LabConfig, WrittenJsonReadsBackTheSame) {
  hardware::LabConfig c = read_lab_config(kExample, 2);
  c.tracker = hardware::TrackerKind::kIgtl;
  c.igtl.host = "127.0.0.1";
  c.igtl.port = 18944;
  c.igtl.tools = {"Tip1ToTracker", "Tip2ToTracker"};
  const hardware::LabConfig back = parse_lab_config(lab_config_json(c), 2);
  EXPECT_EQ(back.tracker, hardware::TrackerKind::kIgtl);
  EXPECT_EQ(back.igtl.tools, c.igtl.tools);
  EXPECT_EQ(back.igtl.port, 18944);
  ASSERT_EQ(back.modbus.channels.size(), c.modbus.channels.size());
  for (std::size_t i = 0; i < c.modbus.channels.size(); ++i) {
    EXPECT_EQ(back.modbus.channels[i].address, c.modbus.channels[i].address);
    EXPECT_EQ(back.modbus.channels[i].fma, c.modbus.channels[i].fma);
  }
  EXPECT_NEAR((back.calibration.rotation - c.calibration.rotation).norm(), 0.0, 1e-12);
  EXPECT_EQ(back.safety->slew_kpa_per_s, c.safety->slew_kpa_per_s);
  const hardware::LabConfig ndi = parse_lab_config(lab_config_json(read_lab_config(kExample, 2)), 2);
  EXPECT_EQ(ndi.ndi.port_handles, (std::vector<int>{0x0A, 0x0B}));
  EXPECT_EQ(ndi.ndi.device, "/dev/ttyUSB0");
}

}  // namespace
}  // namespace softarm::server
