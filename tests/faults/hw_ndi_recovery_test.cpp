// Issue 9, item 10, against a real `softarm serve --plant hardware`: faults of the NDI tracker
// that outlasted 20 polls used to end its driver for good (every read then faulted as `plant`,
// and POST /api/estop/reset could not recover it; only a restart could). Now the driver
// re-initialises the device with backoff: once its frames are good again, a reset clears the
// fault, and a trial runs.
#include <gtest/gtest.h>

#include <chrono>
#include <cstdio>
#include <functional>
#include <string>
#include <thread>

#include "tests/faults/hw_lab.hpp"

namespace softarm {
namespace {

using namespace std::chrono_literals;
using testing::ServedLab;
using Json = nlohmann::json;

struct NdiFault {
  const char* name;
  std::function<void(hardware::NdiEmulator&)> inject;
  std::function<void(hardware::NdiEmulator&)> clear;
  std::chrono::milliseconds lasts;  // how long the fault goes on (the scenario, not a wait for a result)
};

TEST(HwNdiRecovery, FaultsThatEndedTheDriverAreRecoveredAndResetClearsThem) {
  ServedLab rig("fma-1");
  // 100 ms per reply: a silent poll (timeout and retry) fails in 0.2 s, so the 20 failed polls
  // after which the old driver gave up were 4 s of silence (0.5 s of bad CRCs or ERROR0C).
  ASSERT_TRUE(rig.serve([](Json& lab) { lab["tracker"]["ndi"]["reply_timeout_ms"] = 100; })) << rig.server().log_text();
  ASSERT_TRUE(rig.wait_state([](const Json& s) { return ServedLab::frames_fresh(s) && ServedLab::idle_and_ok(s); }, 5s))
      << rig.last_state().dump();

  const NdiFault faults[] = {
      {"1.5 s of bad CRCs", [](auto& ndi) { ndi.corrupt_crc(1'000'000); }, [](auto& ndi) { ndi.corrupt_crc(0); },
       1500ms},
      {"1.5 s of ERROR0C to TX", [](auto& ndi) { ndi.reply_error(0x0C, "TX", 1'000'000); },
       [](auto& ndi) { ndi.reply_error(0x0C, "TX", 0); }, 1500ms},
      {"6 s of silence", [](auto& ndi) { ndi.stall(1h); }, [](auto& ndi) { ndi.stall(0ms); }, 6000ms},
      {"a power cycle (back at 9600, tools disabled)", [](auto& ndi) { ndi.power_cycle(); }, [](auto&) {}, 0ms},
  };
  for (const NdiFault& fault : faults) {
    SCOPED_TRACE(fault.name);
    const auto injected = std::chrono::steady_clock::now();
    fault.inject(rig.ndi());
    ASSERT_TRUE(rig.wait_state([](const Json& s) { return s["mode"] == "fault" && s["fault"] == "tracker_lost"; }, 3s))
        << rig.last_state().dump();
    std::this_thread::sleep_until(injected + fault.lasts);
    fault.clear(rig.ndi());
    const auto frames_back_s = rig.wait_state(ServedLab::frames_fresh, 10s);
    ASSERT_TRUE(frames_back_s) << "no good frames after the fault cleared: " << rig.last_state().dump();
    std::printf("[ ndi recovery ] %s: good frames %.0f ms after it cleared\n", fault.name, *frames_back_s * 1e3);
    EXPECT_LT(*frames_back_s, 3.0) << "the next try within the 1 s backoff, then a bring-up";

    ASSERT_EQ(rig.post("/api/estop/reset").status, 200);
    ASSERT_TRUE(rig.wait_state(ServedLab::idle_and_ok, 2s)) << rig.last_state().dump();
    // It stays clear: the tracker is back, not just the fault forgotten.
    EXPECT_FALSE(rig.wait_state([](const Json& s) { return s["mode"] != "idle"; }, 700ms)) << rig.last_state().dump();
  }
  EXPECT_GE(rig.device_counter("reconnects", "tracker"), 4) << "one re-initialisation per fault at least";

  // A trial after all that.
  const auto trial = rig.post("/api/trials", Json{{"name", "after the faults"}, {"estimator", "integral"}}.dump());
  ASSERT_EQ(trial.status, 201) << trial.body;
  EXPECT_TRUE(rig.wait_state([](const Json& s) { return s["mode"] == "running"; }, 2s));
  EXPECT_FALSE(rig.wait_state([](const Json& s) { return s["mode"] != "running"; }, 1s)) << rig.last_state().dump();
  const int status = rig.server().stop();
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << rig.server().log_text();
}

}  // namespace
}  // namespace softarm
