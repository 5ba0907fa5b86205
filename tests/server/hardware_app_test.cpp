// `--plant hardware` end to end without hardware: the App (control loop, safety layer, trial log)
// drives the real NDI / OpenIGTLink and Modbus drivers against emulators backed by the simulated
// plant in real time (hardware/emulated_lab.hpp), through a lab.json written as a user would.
// The tip reaches its target as on the simulated plant; a stalled tracker holds, then faults and
// vents; a dropped Modbus link is made again, a silent module faults as an actuator error (in the
// trial log too); e-stop vents; reset recovers.
#include <gtest/gtest.h>

#include <chrono>
#include <fstream>
#include <mutex>
#include <thread>
#include <vector>

#include "control/presets.hpp"
#include "db/database.hpp"
#include "hardware/emulated_lab.hpp"
#include "server/app.hpp"
#include "server/lab_config.hpp"
#include "tests/closed_loop/reach_support.hpp"
#include "tests/hardware/driver_support.hpp"
#include "tests/server/prometheus_check.hpp"
#include "tests/temp_dir.hpp"

namespace softarm::server {
namespace {

using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;
using testing::wait_until;

struct Rig {
  testing::TempDir dir{"softarm-hil"};
  hardware::EmulatedLab lab;
  std::unique_ptr<App> app;
  std::mutex mutex;
  std::vector<Json> events;

  Rig(const std::string& preset, hardware::TrackerKind tracker) : lab(options(preset, tracker)) {
    lab.start();
    const auto config = dir.file("lab.json");
    std::ofstream(config) << lab_config_json(lab.lab_config()).dump(2);
    app = std::make_unique<App>(AppOptions{preset, "hardware", dir.file("trials.db"), 1.0, 50, config});
    app->on_event([this](const Json& e) {
      std::lock_guard lock(mutex);
      events.push_back(e);
    });
  }
  ~Rig() {
    app.reset();
    lab.stop();
  }
  static hardware::EmulatedLabOptions options(const std::string& preset, hardware::TrackerKind tracker) {
    hardware::EmulatedLabOptions o;
    o.preset = preset;
    o.tracker = tracker;
    return o;
  }
  // Waits until the emulated plant's true tip stays within 1 mm of target for 0.5 s.
  bool reaches(const control::Vec3& target, std::chrono::seconds timeout) {
    const auto end = Clock::now() + timeout;
    auto inside_since = Clock::time_point::max();
    while (Clock::now() < end) {
      if ((lab.true_tip() - target).norm() < 1e-3) {
        if (inside_since == Clock::time_point::max()) inside_since = Clock::now();
        if (Clock::now() - inside_since > 500ms) return true;
      } else {
        inside_since = Clock::time_point::max();
      }
      std::this_thread::sleep_for(10ms);
    }
    return false;
  }
  std::optional<Json> wait_event(const std::string& kind, const std::string& key, const std::string& value,
                                 std::chrono::milliseconds timeout) {
    const auto end = Clock::now() + timeout;
    while (Clock::now() < end) {
      {
        std::lock_guard lock(mutex);
        for (const Json& e : events)
          if (e["event"] == kind && e.contains(key) && e[key] == value) return e;
      }
      std::this_thread::sleep_for(5ms);
    }
    return std::nullopt;
  }
  double applied_kpa(int fmas) {
    double sum = 0.0;
    for (int j = 0; j < fmas; ++j)
      for (double p : lab.applied_kpa(j)) sum += p;
    return sum;
  }
  bool vented(int fmas, std::chrono::milliseconds timeout) {
    return wait_until([&] { return applied_kpa(fmas) == 0.0; }, timeout);
  }
  Json trial(std::int64_t id) { return app->get_trial(id).body; }
};

TEST(HardwareInTheLoop, Fma1ThroughNdiReachesTheTargetThenAStalledTrackerHoldsFaultsAndVents) {
  Rig rig("fma-1", hardware::TrackerKind::kNdi);
  EXPECT_EQ(rig.app->health()["plant"], "hardware");
  const control::Preset preset = *control::find_preset("fma-1");
  const control::Vec3 target = testing::model_tip(preset, 0.7, 0.3);
  TrialRequest request;
  request.name = "through the drivers";
  request.target_m = target;
  const ApiResult started = rig.app->post_trial(request);
  ASSERT_EQ(started.status, 201) << started.body.dump();
  const std::int64_t id = started.body["id"];
  ASSERT_TRUE(rig.reaches(target, 20s)) << "true tip " << rig.lab.true_tip().transpose() << " target "
                                        << target.transpose();
  Json state = rig.app->state();
  EXPECT_EQ(state["mode"], "running");
  EXPECT_EQ(state["safety"], "ok");
  EXPECT_LT(state["tracker_frame_age_s"].get<double>(), 0.1);
  EXPECT_EQ(rig.app->post_disturbance(DisturbanceRequest{control::Vec3(0.01, 0, 0), 1.0}).status, 409);
  const std::string metrics = rig.app->metrics_text();
  EXPECT_NE(metrics.find("softarm_device_ok{device=\"tracker\",health=\"ok\"} 1"), std::string::npos) << metrics;
  EXPECT_NE(metrics.find("softarm_device_frames_total{device=\"tracker\"}"), std::string::npos);
  EXPECT_NE(metrics.find("softarm_safety_state 0"), std::string::npos);
  EXPECT_EQ(prometheus_problems(metrics), "") << metrics;

  // The tracker stops answering: hold (pressures kept) after 100 ms, fault and vent after 500 ms.
  rig.lab.ndi()->stall(1500ms);
  ASSERT_TRUE(rig.wait_event("safety", "state", "hold", 1000ms));
  const auto fault = rig.wait_event("fault", "code", "tracker_lost", 2000ms);
  ASSERT_TRUE(fault);
  EXPECT_EQ((*fault)["trial_id"], id);
  EXPECT_TRUE(rig.vented(1, 500ms));
  for (int i = 0; i < 100 && rig.trial(id)["status"] == "running"; ++i) std::this_thread::sleep_for(10ms);
  EXPECT_EQ(rig.trial(id)["status"], "fault");
  EXPECT_EQ(rig.app->state()["fault"], "tracker_lost");
  EXPECT_EQ(rig.app->post_trial(request).status, 409);  // reset first

  // Once frames flow again, a reset recovers and the next trial reaches its target.
  rig.lab.ndi()->clear_faults();
  ASSERT_TRUE(wait_until([&] { return rig.app->state()["tracker_frame_age_s"].get<double>() < 0.1; }, 3000ms))
      << rig.app->state().dump();
  ASSERT_EQ(rig.app->post_estop_reset().status, 200);
  for (int i = 0; i < 200 && rig.app->state()["mode"] != "idle"; ++i) std::this_thread::sleep_for(10ms);
  state = rig.app->state();
  EXPECT_EQ(state["mode"], "idle");
  EXPECT_EQ(state["safety"], "ok");
  const ApiResult again = rig.app->post_trial(request);
  ASSERT_EQ(again.status, 201) << again.body.dump();
  EXPECT_TRUE(rig.reaches(target, 20s));
  // E-stop vents at once.
  ASSERT_EQ(rig.app->post_estop().status, 200);
  EXPECT_TRUE(rig.vented(1, 900ms));
  const std::int64_t second = again.body["id"];
  for (int i = 0; i < 100 && rig.trial(second)["status"] == "running"; ++i) std::this_thread::sleep_for(10ms);
  EXPECT_EQ(rig.trial(second)["status"], "estop");
  // The hardware plant has no true tip: its trials have only the SPEC columns.
  std::string csv;
  ASSERT_EQ(rig.app
                ->export_samples(id, "csv",
                                 [&](std::string_view chunk) {
                                   csv.append(chunk);
                                   return csv.size() < 4096;
                                 })
                .status,
            200);
  const std::string header = csv.substr(0, csv.find('\n'));
  EXPECT_EQ(header.find("true_tip"), std::string::npos) << header;
  EXPECT_NE(header.find("p13_kpa"), std::string::npos) << header;
}

TEST(HardwareInTheLoop, Fma2ThroughOpenIgtLinkReachesTheTarget) {
  Rig rig("fma-2", hardware::TrackerKind::kIgtl);
  const control::Preset preset = *control::find_preset("fma-2");
  const control::Vec3 target = testing::model_tip(preset, 0.6, 0.4, 0.5);
  TrialRequest request;
  request.name = "two tools over OpenIGTLink";
  request.target_m = target;
  const ApiResult started = rig.app->post_trial(request);
  ASSERT_EQ(started.status, 201) << started.body.dump();
  EXPECT_TRUE(rig.reaches(target, 30s)) << "true tip " << rig.lab.true_tip().transpose() << " target "
                                        << target.transpose();
  ASSERT_EQ(rig.app->stop_trial(started.body["id"]).status, 200);
}

// Issue 9, item 13: a dropped link is made again without ending the trial; a module that stays
// silent is an actuator fault (in the trial log too), and has vented itself meanwhile (item 12).
TEST(HardwareInTheLoop, ADroppedModbusLinkIsSurvivedASilentModuleIsAnActuatorFault) {
  Rig rig("fma-1", hardware::TrackerKind::kNdi);
  const control::Preset preset = *control::find_preset("fma-1");
  TrialRequest request;
  request.name = "link lost";
  request.target_m = testing::model_tip(preset, 0.5, 0.0);
  const ApiResult started = rig.app->post_trial(request);
  ASSERT_EQ(started.status, 201);
  const std::int64_t id = started.body["id"];
  // The link carries the trial's pressures, then the module drops it: the driver makes it again.
  ASSERT_TRUE(wait_until([&] { return rig.applied_kpa(1) > 10.0; }, 3000ms)) << rig.applied_kpa(1) << " kPa";
  const std::uint64_t connections = rig.lab.modbus().connections();
  rig.lab.modbus().drop_connection();
  ASSERT_TRUE(wait_until([&] { return rig.lab.modbus().connections() > connections; }, 2000ms));
  EXPECT_FALSE(rig.wait_event("fault", "code", "actuator", 500ms)) << "a dropped link that came back ended the trial";
  EXPECT_EQ(rig.trial(id)["status"], "running");

  rig.lab.modbus().stall_for(1500ms);
  const auto fault = rig.wait_event("fault", "code", "actuator", 3000ms);
  ASSERT_TRUE(fault);
  EXPECT_EQ((*fault)["trial_id"], id);
  EXPECT_GE(rig.lab.modbus().watchdog_trips(), 1u) << "the module vented itself";
  EXPECT_TRUE(rig.vented(1, 3000ms)) << "the driver reconnects and writes the vent";
  for (int i = 0; i < 100 && rig.trial(id)["status"] == "running"; ++i) std::this_thread::sleep_for(10ms);
  EXPECT_EQ(rig.trial(id)["status"], "fault");
  EXPECT_EQ(rig.app->state()["fault"], "actuator");
  // The fault is in the trial log, with the trial: read back from the database file.
  db::Database log(rig.dir.file("trials.db"), db::DatabaseOptions{.recover_running = false});
  int actuator_faults = 0;
  std::string kinds;
  for (const db::EventRecord& e : log.list_events(id)) {
    kinds += e.kind + " " + e.payload_json + "; ";
    if (e.kind == "fault" && Json::parse(e.payload_json)["code"] == "actuator") ++actuator_faults;
  }
  EXPECT_EQ(actuator_faults, 1) << kinds;
}

}  // namespace
}  // namespace softarm::server
