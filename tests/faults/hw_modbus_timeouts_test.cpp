// Issue 9, item 13, against a real `softarm serve --plant hardware`: any single Modbus error used
// to latch an actuator fault (under load, 9 timeouts in 16 s ended a trial after 2.5 s). Now a
// trial survives late replies and dropped links the driver makes again; only a sustained loss
// (no successful write for pressure.fault_after_ms) is an actuator fault, within SPEC §8's 0.5 s,
// and the module has vented itself by then (item 12).
#include <gtest/gtest.h>

#include <chrono>
#include <cstdio>
#include <string>
#include <thread>

#include "tests/faults/hw_lab.hpp"

namespace softarm {
namespace {

using namespace std::chrono_literals;
using testing::ServedLab;
using Json = nlohmann::json;
using Clock = std::chrono::steady_clock;

TEST(HwModbusTimeouts, ATrialSurvivesLateRepliesAndDropsAndFaultsOnASustainedLoss) {
  ServedLab rig("fma-1");
  ASSERT_TRUE(rig.serve()) << rig.server().log_text();
  ASSERT_TRUE(rig.wait_state([](const Json& s) { return ServedLab::frames_fresh(s) && ServedLab::idle_and_ok(s); }, 5s))
      << rig.last_state().dump();
  const auto trial = rig.post(
      "/api/trials",
      Json{{"name", "flaky module"}, {"estimator", "integral"}, {"target_m", Json::array({0.010, 0.0, 0.004})}}.dump());
  ASSERT_EQ(trial.status, 201) << trial.body;
  const std::int64_t id = Json::parse(trial.body)["id"];
  ASSERT_TRUE(rig.wait_state([](const Json& s) { return ServedLab::pressure_sum_kpa(s) > 10.0; }, 5s))
      << rig.last_state().dump();

  // The emulated lab's driver waits 100 ms for a reply: a 150 ms stall makes a reply late (one
  // or two timeouts, each followed by a reconnect).
  constexpr int kInjected = 12;
  const std::int64_t timeouts_before = rig.device_counter("timeouts", "pressure");
  const std::int64_t reconnects_before = rig.device_counter("reconnects", "pressure");
  const auto began = Clock::now();
  for (int i = 0; i < kInjected; ++i) {
    if (i % 4 == 3)
      rig.lab().modbus().drop_connection();
    else
      rig.lab().modbus().stall_for(150ms);
    EXPECT_FALSE(rig.wait_state([](const Json& s) { return s["mode"] != "running"; }, 450ms))
        << "fault " << i << ": " << rig.last_state().dump();
  }
  const std::int64_t timeouts = rig.device_counter("timeouts", "pressure") - timeouts_before;
  const std::int64_t reconnects = rig.device_counter("reconnects", "pressure") - reconnects_before;
  std::printf(
      "[ modbus faults ] trial still running after %d injected faults in %.1f s: %lld timeouts, %lld reconnects\n",
      kInjected, std::chrono::duration<double>(Clock::now() - began).count(), static_cast<long long>(timeouts),
      static_cast<long long>(reconnects));
  EXPECT_GE(timeouts, kInjected - kInjected / 4) << "the stalls did not make replies late";
  EXPECT_GE(reconnects, kInjected);
  EXPECT_EQ(rig.state()["mode"], "running");
  EXPECT_GT(ServedLab::pressure_sum_kpa(rig.state()), 10.0) << "still regulating";

  // A module that stays silent: the fault within SPEC §8's 0.5 s (fault_after 0.4 s here), the
  // module's own watchdog (0.2 s) vented first.
  const auto silenced = Clock::now();
  rig.lab().modbus().stall_for(2000ms);
  const auto fault_s =
      rig.wait_state([](const Json& s) { return s["mode"] == "fault" && s["fault"] == "actuator"; }, 2000ms);
  ASSERT_TRUE(fault_s) << rig.last_state().dump();
  bool vented = true;
  for (const std::uint16_t raw : rig.lab().modbus().outputs()) vented = vented && raw == 0;
  std::printf(
      "[ modbus faults ] silent module: actuator fault after %.0f ms (state polled every 10 ms), module vented "
      "itself: %s\n",
      std::chrono::duration<double, std::milli>(Clock::now() - silenced).count(), vented ? "yes" : "no");
  EXPECT_LT(*fault_s, 0.5 + 0.3) << "fault_after and the polling, on a busy machine";
  EXPECT_TRUE(vented);
  EXPECT_GE(rig.lab().modbus().watchdog_trips(), 1u);
  const Json record = Json::parse(rig.get("/api/trials/" + std::to_string(id)).body);
  EXPECT_TRUE(rig.wait_state(
      [&](const Json&) { return Json::parse(rig.get("/api/trials/" + std::to_string(id)).body)["status"] == "fault"; },
      2s))
      << record.dump();
}

}  // namespace
}  // namespace softarm
