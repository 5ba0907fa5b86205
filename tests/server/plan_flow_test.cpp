// One trial plan run both ways: headless (`softarm simulate --plan FILE --out CSV`) and on a real
// `softarm serve` (fma-1, simulated plant at --time-scale, `POST /api/trials` with the plan, the
// trial's CSV downloaded). The target and estimator columns must agree sample by sample (and so
// does every other column), each step must come as a `plan_step` event at its time, and a bad
// plan must come back as one 422 listing every problem.
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "control/presets.hpp"
#include "server/api.hpp"
#include "tests/closed_loop/model_tip.hpp"
#include "tests/server/serve_support.hpp"
#include "tests/server/ws_client.hpp"
#include "tests/temp_dir.hpp"

namespace softarm {
namespace {

using namespace std::chrono_literals;
using server::Json;
using testing::http;

Json vec(const control::Vec3& v) { return Json::array({v.x(), v.y(), v.z()}); }

struct Csv {
  std::vector<std::string> header;
  std::vector<std::vector<std::string>> rows;
  int column(const std::string& name) const {
    for (std::size_t i = 0; i < header.size(); ++i)
      if (header[i] == name) return static_cast<int>(i);
    return -1;
  }
};

std::vector<std::string> split(const std::string& line) {
  std::vector<std::string> out;
  std::stringstream s(line);
  for (std::string cell; std::getline(s, cell, ',');) out.push_back(cell);
  if (!line.empty() && line.back() == ',') out.emplace_back();
  return out;
}

Csv parse_csv(const std::string& text) {
  Csv csv;
  std::stringstream s(text);
  std::string line;
  if (std::getline(s, line)) csv.header = split(line);
  while (std::getline(s, line))
    if (!line.empty()) csv.rows.push_back(split(line));
  return csv;
}

std::string slurp(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

// fma-1: two targets, an estimator switch to a fresh RBFNN, a force, a gain change and a sine
// about the second target.
Json test_plan() {
  const control::Preset preset = *control::find_preset("fma-1");
  return Json{
      {"preset", "fma-1"},
      {"duration_s", 4.0},
      {"steps",
       Json::array(
           {Json{{"t_s", 0}, {"target_m", vec(testing::model_tip(preset, 0.7, 0.3))}, {"estimator", "integral"}},
            Json{{"t_s", 1.0}, {"estimator", "rbfnn"}, {"rbfnn", "default"}},
            Json{{"t_s", 1.5}, {"force_n", Json::array({0.002, 0, 0})}, {"force_duration_s", 1.0}},
            Json{{"t_s", 2.25}, {"target_m", vec(testing::model_tip(preset, 0.5, -0.4))}},
            Json{{"t_s", 3.0}, {"gains", Json{{"kp", 0.25}}}, {"estimator", "integral"}},
            Json{{"t_s", 3.25},
                 {"path", Json{{"kind", "sine"}, {"axis", "x"}, {"amplitude_m", 0.001}, {"period_s", 0.5}}}}})}};
}

TEST(PlanFlow, HeadlessAndServerRunsAgreeSampleBySample) {
  const testing::TempDir dir("softarm-plan");
  const Json plan = test_plan();
  { std::ofstream(dir.file("plan.json")) << plan.dump(2); }
  testing::ChildProcess headless({SOFTARM_BIN, "simulate", "--plan", dir.file("plan.json").string(), "--out",
                                  dir.file("headless.csv").string(), "--quiet"},
                                 dir.file("simulate.log"));
  ASSERT_EQ(headless.wait(), 0) << headless.log_text();

  testing::ServeProcess server(dir.file("trials.db"), dir.file("serve.log"),
                               {"--preset", "fma-1", "--time-scale", "5"});
  ASSERT_GT(server.port, 0) << server.log_text();
  testing::WsClient ws;
  ASSERT_EQ(ws.connect(static_cast<std::uint16_t>(server.port), std::string("/ws?token=") + testing::kServeToken),
            101u);
  ASSERT_TRUE(ws.read_type("hello"));

  const auto started = http(server.port, "POST", "/api/trials", Json{{"name", "plan"}, {"plan", plan}}.dump());
  ASSERT_EQ(started.status, 201) << started.body;
  const std::int64_t id = Json::parse(started.body)["id"];

  // Every step as an event, in order, at its time, until the trial's end.
  std::vector<Json> steps;
  bool ended = false;
  const auto deadline = std::chrono::steady_clock::now() + 30s;
  while (!ended && std::chrono::steady_clock::now() < deadline) {
    const std::optional<Json> m = ws.read(2000ms);
    if (!m) continue;
    if ((*m)["type"] != "event") continue;
    if ((*m)["event"] == "plan_step" && (*m)["trial_id"] == id) steps.push_back(*m);
    if ((*m)["event"] == "trial" && (*m)["trial_id"] == id && (*m)["status"] != "running") ended = true;
  }
  ASSERT_TRUE(ended) << server.log_text();
  ASSERT_EQ(steps.size(), plan["steps"].size());
  for (std::size_t i = 0; i < steps.size(); ++i) {
    EXPECT_EQ(steps[i]["index"], static_cast<int>(i));
    EXPECT_EQ(steps[i]["step"], plan["steps"][i]);
    // At the tick of its t_s (1 ms), in plant time counted from the trial's start.
    EXPECT_NEAR(steps[i]["t_s"].get<double>(), plan["steps"][i]["t_s"].get<double>(), 1e-6) << "step " << i;
  }

  Json trial;
  for (int i = 0; i < 200; ++i) {
    trial = Json::parse(http(server.port, "GET", "/api/trials/" + std::to_string(id)).body);
    if (trial["status"] != "running" && trial.contains("plan_steps") && trial["plan_steps"].size() == steps.size())
      break;
    std::this_thread::sleep_for(25ms);
  }
  EXPECT_EQ(trial["status"], "completed");
  ASSERT_EQ(trial["plan_steps"].size(), steps.size()) << trial.dump();
  // (Stored configs come back with their keys sorted.)
  EXPECT_EQ(nlohmann::json::parse(trial["config"]["plan"].dump()), nlohmann::json::parse(plan.dump()));
  EXPECT_NEAR(trial["plan_steps"][3]["t_s"].get<double>(), 2.25, 1e-6);

  const auto download = http(server.port, "GET", "/api/trials/" + std::to_string(id) + "/samples.csv");
  ASSERT_EQ(download.status, 200);
  const Csv served = parse_csv(download.body);
  const Csv local = parse_csv(slurp(dir.file("headless.csv")));
  ASSERT_EQ(served.rows.size(), 4000u);
  ASSERT_EQ(local.rows.size(), served.rows.size());
  // Every column the same, bit for bit: target and estimator as the issue asks, and with them the
  // whole closed loop (same plant, same noise, same commands at the same ticks). Only t_s may
  // differ in its last digits (the server sums its periods, the headless run multiplies).
  int differing = 0;
  ASSERT_EQ(local.header, served.header);
  for (std::size_t c = 0; c < local.header.size(); ++c) {
    const std::string& name = local.header[c];
    for (std::size_t r = 0; r < local.rows.size() && differing < 5; ++r) {
      const std::string& a = local.rows[r][c];
      const std::string& b = served.rows[r][c];
      const bool same = name == "t_s" ? std::abs(std::stod(a) - std::stod(b)) < 1e-9 : a == b;
      if (!same) {
        ++differing;
        ADD_FAILURE() << name << " differs at sample " << r << ": headless " << a << ", server " << b;
      }
    }
  }
  // The switches land where the plan puts them.
  const int estimator = served.column("estimator");
  EXPECT_EQ(served.rows[999][static_cast<std::size_t>(estimator)], "integral");
  EXPECT_EQ(served.rows[1000][static_cast<std::size_t>(estimator)], "rbfnn");
  EXPECT_EQ(served.rows[3000][static_cast<std::size_t>(estimator)], "integral");

  // What the last step left in force is what the server reports.
  const Json config = Json::parse(http(server.port, "GET", "/api/config").body);
  EXPECT_DOUBLE_EQ(config["gains"]["kp"].get<double>(), 0.25);
  EXPECT_EQ(config["estimator"], "integral");
  // The sine moved the target from 3.25 s on, about the second target.
  const int target_x = served.column("target_x_m");
  const double centre_x = plan["steps"][3]["target_m"][0].get<double>();
  EXPECT_EQ(std::stod(served.rows[3250][static_cast<std::size_t>(target_x)]), centre_x);
  EXPECT_NEAR(std::stod(served.rows[3375][static_cast<std::size_t>(target_x)]), centre_x + 0.001, 1e-9);
}

TEST(PlanFlow, ABadPlanIsOne422ListingEveryProblem) {
  const testing::TempDir dir("softarm-plan");
  testing::ServeProcess server(dir.file("trials.db"), dir.file("serve.log"),
                               {"--preset", "fma-1", "--time-scale", "5"});
  ASSERT_GT(server.port, 0) << server.log_text();
  // Shape problems: all at once.
  const Json shape = Json::parse(R"({"preset": "fma-1", "duration_s": 5, "steps": [
    {"t_s": 0, "target_m": [0.1]}, {"t_s": 2, "estimator": "kalman"}, {"t_s": 1, "speed": 2, "gains": {"kp": 0.3}}]})");
  auto r = http(server.port, "POST", "/api/trials", Json{{"name", "bad"}, {"plan", shape}}.dump());
  ASSERT_EQ(r.status, 422) << r.body;
  Json error = Json::parse(r.body)["error"];
  EXPECT_EQ(error["code"], "invalid_plan");
  ASSERT_EQ(error["problems"].size(), 4u) << error.dump(2);
  for (const Json& p : error["problems"]) {
    EXPECT_TRUE(p["step"].is_number()) << p.dump();
    EXPECT_TRUE(p["field"].is_string()) << p.dump();
    EXPECT_FALSE(p["message"].get<std::string>().empty()) << p.dump();
  }
  // The complete check: unreachable targets and unstable gains, each with its step.
  const Json check = Json::parse(R"({"preset": "fma-1", "duration_s": 5, "steps": [
    {"t_s": 0, "target_m": [0.5, 0.0, 0.5]}, {"t_s": 1, "gains": {"km": 1}}, {"t_s": 2, "target_m": [0.3, 0.0, 0.0]}]})");
  r = http(server.port, "POST", "/api/trials", Json{{"name", "bad"}, {"plan", check}}.dump());
  ASSERT_EQ(r.status, 422) << r.body;
  error = Json::parse(r.body)["error"];
  ASSERT_EQ(error["problems"].size(), 3u) << error.dump(2);
  EXPECT_EQ(error["problems"][0]["step"], 0);
  EXPECT_EQ(error["problems"][0]["field"], "target_m");
  EXPECT_EQ(error["problems"][1]["field"], "gains");
  EXPECT_EQ(error["problems"][2]["step"], 2);
  // A plan for another preset.
  Json other = check;
  other["preset"] = "fma-2";
  other["steps"] = Json::array({Json{{"t_s", 0}, {"estimator", "rbfnn"}}});
  r = http(server.port, "POST", "/api/trials", Json{{"name", "bad"}, {"plan", other}}.dump());
  ASSERT_EQ(r.status, 422) << r.body;
  EXPECT_EQ(Json::parse(r.body)["error"]["problems"][0]["field"], "preset");
  // The plan sets the duration: both is a bad request.
  r = http(server.port, "POST", "/api/trials", Json{{"name", "bad"}, {"plan", other}, {"duration_s", 3}}.dump());
  EXPECT_EQ(r.status, 400) << r.body;
  // Nothing was started.
  const Json trials = Json::parse(http(server.port, "GET", "/api/trials").body);
  EXPECT_EQ(trials["total"], 0);
}

}  // namespace
}  // namespace softarm
