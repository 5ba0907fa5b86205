// A lab's headless session against a real `softarm serve` process (fma-1, simulated plant, sped
// up), over HTTP and the WebSocket stream only, as a user's script would run it: a trial with each
// estimator, the target moved mid-trial, convergence watched on the stream, stop, every sample
// downloaded (CSV and JSON, seq without gaps), the figure and a comparison decoded, and cleanup.
#include <gtest/gtest.h>

#include <opencv2/imgcodecs.hpp>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <sstream>
#include <string>

#include "control/presets.hpp"
#include "db/database.hpp"
#include "server/api.hpp"
#include "tests/closed_loop/reach_support.hpp"
#include "tests/server/prometheus_check.hpp"
#include "tests/server/serve_support.hpp"
#include "tests/server/ws_client.hpp"
#include "tests/temp_dir.hpp"

namespace softarm {
namespace {

using namespace std::chrono_literals;
using server::Json;
using testing::http;

constexpr double kTimeScale = 5.0;

Json vec(const control::Vec3& v) { return Json::array({v.x(), v.y(), v.z()}); }

control::Vec3 vec3(const Json& a) { return control::Vec3(a[0].get<double>(), a[1].get<double>(), a[2].get<double>()); }

// Reads the stream until the tip has stayed within tolerance of `target` for hold_s of plant
// time in trial `id`; returns that plant time, or a negative number on timeout.
double watch_converge(testing::WsClient& ws, std::int64_t id, const control::Vec3& target, std::chrono::seconds timeout,
                      std::vector<std::string>& events) {
  constexpr double kTolerance = 1e-3;
  constexpr double kHold = 0.5;
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  double inside_since = -1.0;
  while (std::chrono::steady_clock::now() < deadline) {
    const std::optional<Json> m = ws.read(2000ms);
    if (!m) return -1.0;
    if ((*m)["type"] == "event") {
      events.push_back((*m)["event"].get<std::string>());
      continue;
    }
    if ((*m)["type"] != "state" || (*m)["trial_id"] != id) continue;
    if ((vec3((*m)["target_m"]) - target).norm() > 1e-9) continue;  // the new target not yet applied
    const double t = (*m)["t_s"].get<double>();
    if ((vec3((*m)["tip_m"]) - target).norm() < kTolerance) {
      if (inside_since < 0.0) inside_since = t;
      if (t - inside_since >= kHold) return t;
    } else {
      inside_since = -1.0;
    }
  }
  return -1.0;
}

Json wait_until_not_running(int port, std::int64_t id) {
  for (int i = 0; i < 200; ++i) {
    const auto r = http(port, "GET", "/api/trials/" + std::to_string(id));
    if (r.status == 200) {
      Json trial = Json::parse(r.body);
      if (trial["status"] != "running") return trial;
    }
    std::this_thread::sleep_for(25ms);
  }
  return Json();
}

cv::Mat decode(const std::string& png) {
  return cv::imdecode(std::vector<std::uint8_t>(png.begin(), png.end()), cv::IMREAD_COLOR);
}

TEST(LabFlow, TrialsWithBothEstimatorsOverHttpAndTheStream) {
  const testing::TempDir dir("softarm-lab");
  testing::ServeProcess server(dir.file("trials.db"), dir.file("serve.log"),
                               {"--preset", "fma-1", "--time-scale", std::to_string(kTimeScale)});
  ASSERT_GT(server.port, 0) << server.log_text();

  const auto health = http(server.port, "GET", "/api/health", "", "");
  ASSERT_EQ(health.status, 200);
  EXPECT_EQ(Json::parse(health.body)["preset"], "fma-1");
  EXPECT_EQ(http(server.port, "GET", "/api/state", "", "").status, 401);

  testing::WsClient ws;
  ASSERT_EQ(ws.connect(static_cast<std::uint16_t>(server.port), std::string("/ws?token=") + testing::kServeToken),
            101u);
  const std::optional<Json> hello = ws.read_type("hello");
  ASSERT_TRUE(hello);
  EXPECT_EQ((*hello)["config"]["preset"], "fma-1");

  const control::Preset preset = *control::find_preset("fma-1");
  const control::Vec3 first = testing::model_tip(preset, 0.7, 0.3);
  const control::Vec3 second = testing::model_tip(preset, 0.5, -0.4);
  std::vector<std::int64_t> ids;
  std::vector<std::string> events;
  for (const std::string estimator : {"integral", "rbfnn"}) {
    SCOPED_TRACE(estimator);
    const Json request{{"name", "lab " + estimator}, {"estimator", estimator}, {"target_m", vec(first)}};
    const auto started = http(server.port, "POST", "/api/trials", request.dump());
    ASSERT_EQ(started.status, 201) << started.body;
    const std::int64_t id = Json::parse(started.body)["id"];
    ids.push_back(id);
    // A second trial while this one runs is refused.
    EXPECT_EQ(http(server.port, "POST", "/api/trials", R"({"name":"x","estimator":"integral"})").status, 409);

    // tolerance targets: std::to_string keeps 6 decimals, so compare with what the server took
    const control::Vec3 a = vec3(vec(first));
    const double t_first = watch_converge(ws, id, a, 60s, events);
    ASSERT_GT(t_first, 0.0) << "did not converge on the first target";
    EXPECT_LT(t_first, 10.5);
    const auto moved = http(server.port, "POST", "/api/target", Json{{"target_m", vec(second)}}.dump());
    ASSERT_EQ(moved.status, 200) << moved.body;
    const control::Vec3 b = vec3(vec(second));
    const double t_second = watch_converge(ws, id, b, 60s, events);
    ASSERT_GT(t_second, 0.0) << "did not converge on the moved target";
    EXPECT_LT(t_second - t_first, 10.5);
    const auto state = Json::parse(http(server.port, "GET", "/api/state").body);
    EXPECT_EQ(state["mode"], "running");
    EXPECT_EQ(state["estimator"], estimator);

    ASSERT_EQ(http(server.port, "POST", "/api/trials/" + std::to_string(id) + "/stop").status, 200);
    const Json trial = wait_until_not_running(server.port, id);
    ASSERT_FALSE(trial.is_null());
    EXPECT_EQ(trial["status"], "stopped");
    const std::int64_t samples = trial["samples"];
    EXPECT_GT(samples, static_cast<std::int64_t>(t_second * 1000.0) - 1);
    const Json metrics = trial["metrics"];
    EXPECT_EQ(metrics["samples"], samples);
    EXPECT_EQ(metrics["dropped_samples"], 0);
    EXPECT_LT(metrics["x"]["final_error_m"].get<double>(), 1e-3);
    // measured on the wall clock: the plant ran at most kTimeScale times faster
    EXPECT_GT(metrics["wall_time_s"].get<double>(), 0.0);
    EXPECT_LE(metrics["realtime_factor"].get<double>(), kTimeScale * 1.05);

    // CSV: the SPEC's columns in order, then the true tip; every tick from seq 0 without a gap;
    // the target columns show the first target, then the second.
    const auto csv = http(server.port, "GET", "/api/trials/" + std::to_string(id) + "/samples.csv");
    ASSERT_EQ(csv.status, 200);
    EXPECT_NE(csv.headers.find("text/csv"), std::string::npos);
    std::istringstream lines(csv.body);
    std::string line;
    std::getline(lines, line);
    EXPECT_EQ(line,
              "seq,t_s,mode,estimator,tip_x_m,tip_y_m,tip_z_m,target_x_m,target_y_m,target_z_m,"
              "theta1_rad,phi1_rad,theta_hat1_rad,phi_hat1_rad,u1,delta_hat1,p11_kpa,p12_kpa,p13_kpa,"
              "true_tip_x_m,true_tip_y_m,true_tip_z_m");
    std::int64_t expect = 0;
    bool saw_second = false;
    while (std::getline(lines, line)) {
      std::vector<std::string> cells;
      std::stringstream row(line);
      for (std::string cell; std::getline(row, cell, ',');) cells.push_back(cell);
      ASSERT_EQ(cells.size(), 22u) << line;
      ASSERT_EQ(std::stoll(cells[0]), expect) << "gap in seq";
      EXPECT_EQ(cells[2], "running");
      EXPECT_EQ(cells[3], estimator);
      const double target_x = std::stod(cells[7]);
      if (std::abs(target_x - b.x()) < 1e-9) {
        saw_second = true;
      } else if (!saw_second) {
        EXPECT_NEAR(target_x, a.x(), 1e-9);
      }
      ++expect;
    }
    EXPECT_EQ(expect, samples);
    EXPECT_TRUE(saw_second);
    // JSON: the same samples with the trial and its columns
    const auto json = http(server.port, "GET", "/api/trials/" + std::to_string(id) + "/samples.json");
    ASSERT_EQ(json.status, 200);
    const Json all = Json::parse(json.body);
    EXPECT_EQ(all["trial"]["id"], id);
    EXPECT_EQ(all["columns"].size(), 22u);
    ASSERT_EQ(all["samples"].size(), static_cast<std::size_t>(samples));
    EXPECT_EQ(all["samples"].back()[0], samples - 1);
  }

  // The figure of one trial and the comparison of both estimators decode as PNGs.
  const auto png = http(server.port, "GET", "/api/trials/" + std::to_string(ids[0]) + "/plot.png?width=900&height=700");
  ASSERT_EQ(png.status, 200);
  EXPECT_NE(png.headers.find("image/png"), std::string::npos);
  const cv::Mat figure = decode(png.body);
  EXPECT_EQ(figure.cols, 900);
  EXPECT_EQ(figure.rows, 700);
  const auto compared =
      http(server.port, "GET", "/api/trials/" + std::to_string(ids[0]) + "/plot.png?compare=" + std::to_string(ids[1]));
  ASSERT_EQ(compared.status, 200);
  EXPECT_FALSE(decode(compared.body).empty());

  const Json list = Json::parse(http(server.port, "GET", "/api/trials").body);
  ASSERT_EQ(list["trials"].size(), 2u);
  for (const Json& t : list["trials"]) {
    EXPECT_EQ(t["status"], "stopped");
    EXPECT_TRUE(t["metrics"].is_object());
  }
  EXPECT_GE(std::count(events.begin(), events.end(), "trial"), 2);  // start and end events
  const auto metrics = http(server.port, "GET", "/metrics");
  EXPECT_NE(metrics.body.find("softarm_db_samples_dropped_total 0"), std::string::npos);
  EXPECT_NE(metrics.body.find("softarm_ws_clients 1"), std::string::npos);
  EXPECT_EQ(server::prometheus_problems(metrics.body), "") << metrics.body;  // App's and the transport's, one text

  ASSERT_EQ(http(server.port, "DELETE", "/api/trials/" + std::to_string(ids[0])).status / 100, 2);
  EXPECT_EQ(http(server.port, "GET", "/api/trials/" + std::to_string(ids[0])).status, 404);
  ws.close();
  const int status = server.stop();
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << server.log_text();
}

// The anti-windup switch over the API of a real `softarm serve` on paper-sim (where it is off by
// default): PUT /api/estimator's "anti_windup" (400 for anything but a bool), the same field of
// the WebSocket `estimator` message, GET /api/config and /api/state showing it, a trial's config
// recording the setting it started with, and a switch in the middle of a trial in its events.
TEST(LabFlow, AntiWindupSwitchOverHttpAndTheStreamIsRecordedWithTheTrial) {
  const testing::TempDir dir("softarm-aw");
  testing::ServeProcess server(dir.file("trials.db"), dir.file("serve.log"),
                               {"--preset", "paper-sim", "--time-scale", std::to_string(kTimeScale)});
  ASSERT_GT(server.port, 0) << server.log_text();
  const auto config = [&] { return Json::parse(http(server.port, "GET", "/api/config").body); };
  const auto state = [&] { return Json::parse(http(server.port, "GET", "/api/state").body); };
  EXPECT_EQ(config()["anti_windup"], false) << "paper-sim runs (12) as written";
  EXPECT_EQ(state()["anti_windup"], false);

  for (const char* bad : {R"("yes")", "1", "0", "[true]", "{}"}) {  // null: left out, as every optional field
    const auto refused = http(server.port, "PUT", "/api/estimator",
                              std::string(R"({"estimator":"integral","anti_windup":)") + bad + "}");
    EXPECT_EQ(refused.status, 400) << bad << ": " << refused.body;
    EXPECT_NE(refused.body.find("anti_windup"), std::string::npos) << refused.body;
  }
  EXPECT_EQ(config()["anti_windup"], false) << "a refused request changes nothing";

  const auto on = http(server.port, "PUT", "/api/estimator", R"({"estimator":"integral","anti_windup":true})");
  ASSERT_EQ(on.status, 200) << on.body;
  EXPECT_EQ(Json::parse(on.body)["anti_windup"], true);
  EXPECT_EQ(config()["anti_windup"], true);
  bool applied = false;  // the loop takes the command at its next tick
  for (int i = 0; i < 200 && !applied; ++i) {
    applied = state()["anti_windup"] == true;
    if (!applied) std::this_thread::sleep_for(10ms);
  }
  EXPECT_TRUE(applied) << "the loop's state never showed anti-windup on";
  // Leaving the field out keeps the setting.
  ASSERT_EQ(http(server.port, "PUT", "/api/estimator", R"({"estimator":"integral"})").status, 200);
  EXPECT_EQ(config()["anti_windup"], true);

  const auto started =
      http(server.port, "POST", "/api/trials", R"({"name":"aw","estimator":"integral","target_m":[0.5,0.8,0]})");
  ASSERT_EQ(started.status, 201) << started.body;
  const std::int64_t id = Json::parse(started.body)["id"];
  // Switched off in the middle of the trial, over the stream.
  testing::WsClient ws;
  ASSERT_EQ(ws.connect(static_cast<std::uint16_t>(server.port), std::string("/ws?token=") + testing::kServeToken),
            101u);
  ASSERT_TRUE(ws.read_type("hello"));
  ws.send(Json{{"type", "estimator"}, {"id", 1}, {"estimator", "integral"}, {"anti_windup", "off"}});
  const std::optional<Json> error = ws.read_type("error");
  ASSERT_TRUE(error);
  EXPECT_NE(error->dump().find("anti_windup"), std::string::npos) << error->dump();
  ws.send(Json{{"type", "estimator"}, {"id", 2}, {"estimator", "integral"}, {"anti_windup", false}});
  const std::optional<Json> ack = ws.read_type("ack");
  ASSERT_TRUE(ack);
  EXPECT_EQ((*ack)["id"], 2);
  EXPECT_EQ(config()["anti_windup"], false);
  ASSERT_EQ(http(server.port, "POST", "/api/trials/" + std::to_string(id) + "/stop").status, 200);
  const Json trial = wait_until_not_running(server.port, id);
  ASSERT_FALSE(trial.is_null());
  EXPECT_EQ(trial["config"]["anti_windup"], true) << "the setting the trial started with";
  ws.close();
  const int status = server.stop();
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << server.log_text();

  db::DatabaseOptions options;
  options.recover_running = false;
  db::Database database(dir.file("trials.db"), options);
  bool switch_logged = false;
  for (const db::EventRecord& e : database.list_events(id)) {
    if (e.kind != "estimator") continue;
    const Json payload = Json::parse(e.payload_json);
    switch_logged = switch_logged || payload["anti_windup"] == false;
  }
  EXPECT_TRUE(switch_logged) << "the switch in the middle of the trial is not in its events";
}

// Reference shaping over the API of a real `softarm serve`: `--shaping on` on fma-1 (whose
// preset has it off), PUT /api/estimator's "shaping" (400 for anything but a bool) and the
// WebSocket `estimator` message's, GET /api/config and /api/state showing it, a trial's config
// recording the setting it started with, and a switch in the middle of a trial in its events.
TEST(LabFlow, ShapingSwitchOverHttpAndTheStreamIsRecordedWithTheTrial) {
  const testing::TempDir dir("softarm-shaping");
  testing::ServeProcess server(dir.file("trials.db"), dir.file("serve.log"),
                               {"--preset", "fma-1", "--shaping", "on", "--time-scale", std::to_string(kTimeScale)});
  ASSERT_GT(server.port, 0) << server.log_text();
  const auto config = [&] { return Json::parse(http(server.port, "GET", "/api/config").body); };
  const auto state = [&] { return Json::parse(http(server.port, "GET", "/api/state").body); };
  EXPECT_EQ(config()["shaping"], true) << "--shaping on overrides the preset's";
  EXPECT_EQ(state()["shaping"], true);
  for (const char* bad : {R"("on")", "1", "[true]"}) {
    const auto refused =
        http(server.port, "PUT", "/api/estimator", std::string(R"({"estimator":"integral","shaping":)") + bad + "}");
    EXPECT_EQ(refused.status, 400) << bad << ": " << refused.body;
    EXPECT_NE(refused.body.find("shaping"), std::string::npos) << refused.body;
  }
  const auto on = http(server.port, "PUT", "/api/estimator", R"({"estimator":"integral","shaping":false})");
  ASSERT_EQ(on.status, 200) << on.body;
  EXPECT_EQ(Json::parse(on.body)["shaping"], false);
  EXPECT_EQ(config()["shaping"], false);
  bool applied = false;  // the loop takes the command at its next tick
  for (int i = 0; i < 200 && !applied; ++i) {
    applied = state()["shaping"] == false;
    if (!applied) std::this_thread::sleep_for(10ms);
  }
  EXPECT_TRUE(applied) << "the loop's state never showed shaping off";
  ASSERT_EQ(http(server.port, "PUT", "/api/estimator", R"({"estimator":"integral"})").status, 200);
  EXPECT_EQ(config()["shaping"], false) << "left out, the setting stays";

  const auto started = http(server.port, "POST", "/api/trials",
                            R"({"name":"shaped","estimator":"integral","target_m":[0.009,0,0.004]})");
  ASSERT_EQ(started.status, 201) << started.body;
  const std::int64_t id = Json::parse(started.body)["id"];
  testing::WsClient ws;
  ASSERT_EQ(ws.connect(static_cast<std::uint16_t>(server.port), std::string("/ws?token=") + testing::kServeToken),
            101u);
  ASSERT_TRUE(ws.read_type("hello"));
  ws.send(Json{{"type", "estimator"}, {"id", 1}, {"estimator", "integral"}, {"shaping", "off"}});
  const std::optional<Json> error = ws.read_type("error");
  ASSERT_TRUE(error);
  EXPECT_NE(error->dump().find("shaping"), std::string::npos) << error->dump();
  ws.send(Json{{"type", "estimator"}, {"id", 2}, {"estimator", "integral"}, {"shaping", true}});
  const std::optional<Json> ack = ws.read_type("ack");
  ASSERT_TRUE(ack);
  EXPECT_EQ((*ack)["id"], 2);
  EXPECT_EQ(config()["shaping"], true);
  ASSERT_EQ(http(server.port, "POST", "/api/trials/" + std::to_string(id) + "/stop").status, 200);
  const Json trial = wait_until_not_running(server.port, id);
  ASSERT_FALSE(trial.is_null());
  EXPECT_EQ(trial["config"]["shaping"], false) << "the setting the trial started with";
  ws.close();
  const int status = server.stop();
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << server.log_text();

  db::DatabaseOptions options;
  options.recover_running = false;
  db::Database database(dir.file("trials.db"), options);
  bool switch_logged = false;
  for (const db::EventRecord& e : database.list_events(id)) {
    if (e.kind != "estimator") continue;
    switch_logged = switch_logged || Json::parse(e.payload_json)["shaping"] == true;
  }
  EXPECT_TRUE(switch_logged) << "the switch in the middle of the trial is not in its events";
}

}  // namespace
}  // namespace softarm
