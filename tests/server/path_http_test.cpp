// Moving setpoints over HTTP against a real `softarm serve` (fma-1, simulated plant): an
// unreachable path is refused with its first unreachable point and the nearest reachable one,
// bad fields are all named, a reachable path moves the target in the state, a trial with a path
// records it and its tracking metrics; workspace tips rounded to 6 decimals are accepted.
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>

#include "control/presets.hpp"
#include "control/workspace.hpp"
#include "tests/server/serve_support.hpp"
#include "tests/temp_dir.hpp"

namespace softarm {
namespace {

using namespace std::chrono_literals;
using nlohmann::json;
using testing::http;

struct Server : testing::ServeProcess {
  Server(const std::filesystem::path& db, const std::filesystem::path& log_path)
      : ServeProcess(db, log_path, {"--preset", "fma-1", "--time-scale", "4"}) {}
};

TEST(PathHttp, UnreachablePathIsRefusedWithItsFirstUnreachablePoint) {
  const testing::TempDir dir("softarm-path-http");
  Server server(dir.file("t.db"), dir.file("serve.log"));
  ASSERT_GT(server.port, 0) << server.log_text();
  // x = 5 mm + 12 mm sin(2 pi t / 10) at z = 3 mm leaves fma-1's workspace (15.2 mm from the axis,
  // plus the 0.1 mm tolerance) at t = 1.567 s (tests/control/path_test.cpp works it out).
  const auto refused = http(server.port, "POST", "/api/target",
                            R"({"path":{"kind":"sine","axis":"x","amplitude_m":0.012,"period_s":10,)"
                            R"("center_m":[0.005,0.0,0.003]}})");
  ASSERT_EQ(refused.status, 422) << refused.body;
  const json error = json::parse(refused.body)["error"];
  EXPECT_EQ(error["code"], "unreachable");
  EXPECT_GE(error["t_s"].get<double>(), 1.567);
  EXPECT_LE(error["t_s"].get<double>(), 1.567 + 0.014);
  const double t = error["t_s"];
  EXPECT_NEAR(error["position_m"][0].get<double>(), 0.005 + 0.012 * std::sin(2 * M_PI * t / 10), 1e-9);
  EXPECT_NEAR(error["position_m"][2].get<double>(), 0.003, 1e-12);
  const double nearest_radius = std::hypot(error["nearest_m"][0].get<double>(), error["nearest_m"][2].get<double>());
  const double L = control::find_preset("fma-1")->model.length_m;
  const double s_max = L / 3 * (std::sin(1.45 / 3) + std::sin(2 * 1.45 / 3) + std::sin(1.45));
  EXPECT_NEAR(nearest_radius, s_max, 1e-6);  // on the boundary
  EXPECT_NE(error["message"].get<std::string>().find("nearest reachable point"), std::string::npos);

  // A path that moves y, which fma-1 does not regulate: refused, naming it.
  const auto unregulated = http(server.port, "POST", "/api/target",
                                R"({"path":{"kind":"sine","axis":"y","amplitude_m":0.001,"period_s":5}})");
  EXPECT_EQ(unregulated.status, 422) << unregulated.body;
  EXPECT_NE(unregulated.body.find("does not regulate"), std::string::npos) << unregulated.body;

  // Every bad field in one answer.
  const auto bad = http(server.port, "POST", "/api/target",
                        R"({"path":{"kind":"circle","plane":"xq","radius_m":-1,"period_s":0,"speed":2}})");
  ASSERT_EQ(bad.status, 400) << bad.body;
  const json fields = json::parse(bad.body)["error"]["fields"];
  for (const char* name : {"path.plane", "path.radius_m", "path.period_s", "path.speed"})
    EXPECT_NE(std::find(fields.begin(), fields.end(), json(name)), fields.end()) << name << ": " << bad.body;
}

TEST(PathHttp, PathMovesTheTargetAndATrialRecordsItsTracking) {
  const testing::TempDir dir("softarm-path-http");
  Server server(dir.file("t.db"), dir.file("serve.log"));
  ASSERT_GT(server.port, 0) << server.log_text();
  const auto ok =
      http(server.port, "POST", "/api/target",
           R"({"path":{"kind":"circle","plane":"xz","radius_m":0.002,"period_s":2,"center_m":[0.006,0,0.002]}})");
  ASSERT_EQ(ok.status, 200) << ok.body;
  EXPECT_EQ(json::parse(ok.body)["path"]["kind"], "circle");
  // The state shows the path and a target on the circle that moves.
  const json a = json::parse(http(server.port, "GET", "/api/state").body);
  std::this_thread::sleep_for(100ms);
  const json b = json::parse(http(server.port, "GET", "/api/state").body);
  ASSERT_TRUE(a["path"].is_object()) << a.dump();
  EXPECT_EQ(a["path"]["plane"], "xz");
  EXPECT_GT(b["path"]["t_s"].get<double>(), a["path"]["t_s"].get<double>());
  for (const json* s : {&a, &b}) {
    const double r = std::hypot((*s)["target_m"][0].get<double>() - 0.006, (*s)["target_m"][2].get<double>() - 0.002);
    EXPECT_NEAR(r, 0.002, 1e-9) << s->dump();
  }
  EXPECT_NE(a["target_m"], b["target_m"]);
  // Vented, no path starts: 409 estop; reset, it does.
  ASSERT_EQ(http(server.port, "POST", "/api/estop").status, 200);
  // (The e-stop's answer comes before the loop's next tick applies it.)
  const auto vent_deadline = std::chrono::steady_clock::now() + 5s;
  while (json::parse(http(server.port, "GET", "/api/state").body)["mode"] != "estop" &&
         std::chrono::steady_clock::now() < vent_deadline)
    std::this_thread::sleep_for(5ms);
  const auto vented = http(server.port, "POST", "/api/target",
                           R"({"path":{"kind":"sine","axis":"z","amplitude_m":0.001,"period_s":2}})");
  EXPECT_EQ(vented.status, 409) << vented.body;
  EXPECT_TRUE(json::parse(http(server.port, "GET", "/api/state").body)["path"].is_null())
      << "the e-stop ended the path";
  ASSERT_EQ(http(server.port, "POST", "/api/estop/reset").status, 200);
  ASSERT_EQ(http(server.port, "POST", "/api/target",
                 R"({"path":{"kind":"circle","plane":"xz","radius_m":0.002,"period_s":2,"center_m":[0.006,0,0.002]}})")
                .status,
            200);
  // A point target ends it.
  ASSERT_EQ(http(server.port, "POST", "/api/target", R"({"target_m":[0.006,0,0.002]})").status, 200);
  EXPECT_TRUE(json::parse(http(server.port, "GET", "/api/state").body)["path"].is_null());

  // A trial with a path: 3 s of a 1 s sine, centred on its target_m.
  const auto started = http(server.port, "POST", "/api/trials",
                            R"({"name":"sine","estimator":"integral","target_m":[0.006,0,0.002],"duration_s":3,)"
                            R"("path":{"kind":"sine","axis":"x","amplitude_m":0.001,"period_s":1}})");
  ASSERT_EQ(started.status, 201) << started.body;
  const std::string id = std::to_string(json::parse(started.body)["id"].get<std::int64_t>());
  json trial;
  const auto deadline = std::chrono::steady_clock::now() + 30s;
  do {
    std::this_thread::sleep_for(100ms);
    trial = json::parse(http(server.port, "GET", "/api/trials/" + id).body);
  } while (trial["status"] == "running" && std::chrono::steady_clock::now() < deadline);
  ASSERT_EQ(trial["status"], "completed") << trial.dump();
  const json config = trial["config"].is_string() ? json::parse(trial["config"].get<std::string>()) : trial["config"];
  EXPECT_EQ(config["path"]["kind"], "sine");
  EXPECT_EQ(config["path"]["center_m"][0], 0.006);
  const json tracking = trial["metrics"]["tracking"];
  ASSERT_TRUE(tracking.is_object()) << trial["metrics"].dump();
  EXPECT_EQ(tracking["start_s"], 1.0);
  EXPECT_GT(tracking["x"]["rms_m"].get<double>(), 0.0);
  EXPECT_LT(tracking["x"]["rms_m"].get<double>(), 1e-3);
  EXPECT_TRUE(tracking["x"]["lag_s"].is_number());
  EXPECT_TRUE(tracking["y"]["rms_m"].is_null());  // not regulated
  // The CSV's target columns hold the moving target.
  const std::string csv = http(server.port, "GET", "/api/trials/" + id + "/samples.csv").body;
  EXPECT_GT(std::count(csv.begin(), csv.end(), '\n'), 2900);
}

TEST(PathHttp, WorkspaceTipsWrittenWith6DecimalsAreAccepted) {
  // The issue's case: tips from GET /api/workspace, written with 6 decimals, fall up to 0.5 um
  // outside the reachable set; they are regulated to the nearest reachable point, and the answer
  // says so.
  const testing::TempDir dir("softarm-path-http");
  Server server(dir.file("t.db"), dir.file("serve.log"));
  ASSERT_GT(server.port, 0) << server.log_text();
  const json workspace = json::parse(http(server.port, "GET", "/api/workspace").body);
  const control::Preset preset = *control::find_preset("fma-1");
  int outside = 0;
  for (const json& p : workspace["points_m"]) {
    control::Vec3 rounded;
    for (int k = 0; k < 3; ++k) rounded[k] = std::round(p[static_cast<std::size_t>(k)].get<double>() * 1e6) / 1e6;
    if (control::reach(preset, rounded).reachable) continue;
    if (++outside > 4) continue;  // a few over HTTP are enough
    char body[160];
    std::snprintf(body, sizeof body, R"({"target_m":[%.6f,%.6f,%.6f]})", rounded.x(), rounded.y(), rounded.z());
    const auto answer = http(server.port, "POST", "/api/target", body);
    ASSERT_EQ(answer.status, 200) << body << ": " << answer.body;
    const json a = json::parse(answer.body);
    EXPECT_EQ(a["adjusted"], true) << answer.body;
    EXPECT_LE(a["adjusted_m"].get<double>(), control::kTargetTolerance_m);
    EXPECT_EQ(a["requested_m"][0].get<double>(), rounded.x());
    control::Vec3 used(a["target_m"][0].get<double>(), a["target_m"][1].get<double>(), a["target_m"][2].get<double>());
    EXPECT_TRUE(control::reach(preset, used).reachable) << answer.body;
  }
  EXPECT_GT(outside, 0) << "no rounded workspace tip fell outside: the case the tolerance is for did not occur";
}

}  // namespace
}  // namespace softarm
