// The Foxglove channels (server/foxglove_channels.*): every schema is JSON, every encoder's output
// parses and carries the sample's numbers exactly, the scene's backbone ends at the model's tip.
// That the messages validate against @foxglove/schemas' own schemas is checked by the npm tests
// (tests/browser), with an independent validator.
#include "server/foxglove_channels.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>
#include <string>

#include "control/kinematics.hpp"
#include "control/presets.hpp"
#include "control/workspace.hpp"

namespace softarm::server::foxglove {
namespace {

using nlohmann::json;

control::Sample two_fma_sample() {
  control::Sample s;
  s.seq = 41;
  s.t_s = 12.345678901234567;
  s.mode = control::Mode::kRunning;
  s.estimator = control::EstimatorKind::kRbfnn;
  s.tip_m = control::Vec3(0.001, 0.0573456789012345, -0.0021);
  s.target_m = control::Vec3(0.002, 0.058, 0.0);
  s.fmas = 2;
  for (int j = 0; j < 2; ++j) {
    s.fma[j].theta_rad = 0.1 + j;
    s.fma[j].phi_rad = -0.3 * j;
    s.fma[j].theta_hat_rad = 0.11 + j;
    s.fma[j].phi_hat_rad = 0.2;
    s.fma[j].delta_hat = -1.5e-3;
    s.command[j].u = 12.5 + j;
    s.command[j].pressure_kpa = {1.0 / 3.0, 2.0, 0.0};
  }
  s.has_true_tip = true;
  s.true_tip_m = control::Vec3(0.0011, 0.0572, -0.002);
  return s;
}

TEST(FoxgloveChannels, SchemasAreJsonWithTheirTitles) {
  ASSERT_EQ(channels().size(), 5u);
  for (const Channel& c : channels()) {
    const json schema = json::parse(c.schema);
    EXPECT_EQ(schema.at("title"), c.schema_name) << c.topic;
    EXPECT_EQ(schema.at("type"), "object") << c.topic;
  }
  EXPECT_EQ(channels()[kState].topic, "/softarm/state");
  EXPECT_EQ(channels()[kTip].schema_name, "foxglove.PoseInFrame");
  EXPECT_EQ(channels()[kScene].schema_name, "foxglove.SceneUpdate");
  EXPECT_EQ(channels()[kEvents].schema_name, "foxglove.Log");
}

TEST(FoxgloveChannels, StateCarriesEverySampleFieldExactly) {
  const control::Sample s = two_fma_sample();
  std::string out;
  append_state(s, 7, out);
  const json j = json::parse(out);
  EXPECT_EQ(j["seq"], 41);
  EXPECT_EQ(j["t_s"].get<double>(), s.t_s);
  EXPECT_EQ(j["trial_id"], 7);
  EXPECT_EQ(j["mode"], "running");
  EXPECT_EQ(j["estimator"], "rbfnn");
  EXPECT_EQ(j["tip_m"][1].get<double>(), s.tip_m.y());
  EXPECT_EQ(j["target_m"][0].get<double>(), 0.002);
  ASSERT_EQ(j["segments"].size(), 2u);
  EXPECT_EQ(j["segments"][1]["theta_rad"].get<double>(), 1.1);
  EXPECT_EQ(j["segments"][1]["u"].get<double>(), 13.5);
  EXPECT_EQ(j["segments"][0]["pressure_kpa"][0].get<double>(), 1.0 / 3.0);
  EXPECT_EQ(j["true_tip_m"][2].get<double>(), -0.002);

  control::Sample bare = s;
  bare.has_true_tip = false;
  bare.fma[0].theta_hat_rad = std::numeric_limits<double>::quiet_NaN();
  out.clear();
  append_state(bare, -1, out);
  const json k = json::parse(out);
  EXPECT_TRUE(k["trial_id"].is_null());
  EXPECT_TRUE(k["true_tip_m"].is_null());
  EXPECT_TRUE(k["segments"][0]["theta_hat_rad"].is_null());
}

TEST(FoxgloveChannels, PoseAndTimeStamps) {
  std::string out;
  append_pose(control::Vec3(0.1, 0.2, 0.3), to_ns(1.5), out);
  const json j = json::parse(out);
  EXPECT_EQ(j["timestamp"]["sec"], 1);
  EXPECT_EQ(j["timestamp"]["nsec"], 500000000);
  EXPECT_EQ(j["frame_id"], "base");
  EXPECT_EQ(j["pose"]["position"]["z"].get<double>(), 0.3);
  EXPECT_EQ(j["pose"]["orientation"]["w"], 1);
  EXPECT_EQ(to_ns(-1.0), 0u);
  EXPECT_EQ(to_ns(std::numeric_limits<double>::quiet_NaN()), 0u);
  EXPECT_EQ(to_ns(0.001), 1000000u);
}

TEST(FoxgloveChannels, ArmSceneBackboneEndsAtTheModelTip) {
  const control::Preset preset = *control::find_preset("fma-2");
  const control::ChainModel chain = control::chain_model(preset);
  const control::Sample s = two_fma_sample();
  std::string out;
  append_arm_scene(chain, s, to_ns(s.t_s), out);
  const json j = json::parse(out);
  ASSERT_EQ(j["entities"].size(), 1u);
  const json& arm = j["entities"][0];
  EXPECT_EQ(arm["id"], "arm");
  ASSERT_EQ(arm["lines"].size(), 2u);
  EXPECT_EQ(arm["lines"][0]["points"].size(), static_cast<std::size_t>(chain.n + 1));
  control::JointVars q;
  q.theta_rad = {s.fma[0].theta_rad, s.fma[1].theta_rad};
  q.phi_rad = {s.fma[0].phi_rad, s.fma[1].phi_rad};
  const control::Vec3 tip = control::tip_position(chain, q);
  const json& end = arm["lines"][1]["points"].back();
  EXPECT_NEAR(end["x"].get<double>(), tip.x(), 1e-12);
  EXPECT_NEAR(end["y"].get<double>(), tip.y(), 1e-12);
  EXPECT_NEAR(end["z"].get<double>(), tip.z(), 1e-12);
  // The second FMA starts where the first ends.
  EXPECT_EQ(arm["lines"][1]["points"][0], arm["lines"][0]["points"].back());
  ASSERT_EQ(arm["spheres"].size(), 2u);
  EXPECT_EQ(arm["spheres"][1]["pose"]["position"]["y"].get<double>(), 0.058);
}

TEST(FoxgloveChannels, WorkspaceSceneHasAPointPerSampleUpToItsCap) {
  const control::Preset preset = *control::find_preset("fma-1");
  const std::vector<control::Vec3> few = control::workspace_samples(preset, 300);
  std::string out;
  append_workspace_scene(control::chain_model(preset), few, 0, out);
  const json j = json::parse(out);
  EXPECT_EQ(j["entities"][0]["id"], "workspace");
  EXPECT_EQ(j["entities"][0]["spheres"].size(), few.size());

  // fma-2's workspace, as GET /api/workspace has it: every n-th, at most the cap, the first kept.
  const control::Preset two = *control::find_preset("fma-2");
  const std::vector<control::Vec3> many = control::workspace_samples(two);
  ASSERT_GT(many.size(), kWorkspaceScenePoints);
  out.clear();
  append_workspace_scene(control::chain_model(two), many, 0, out);
  const json k = json::parse(out);
  const json& spheres = k["entities"][0]["spheres"];
  EXPECT_LE(spheres.size(), kWorkspaceScenePoints);
  EXPECT_GT(spheres.size(), kWorkspaceScenePoints / 2);
  EXPECT_EQ(spheres[0]["pose"]["position"]["x"].get<double>(), many[0].x());
}

TEST(FoxgloveChannels, EventsBecomeLogsWithALevel) {
  std::string out;
  append_event_log("trial",
                   R"({"type":"event","event":"trial","trial_id":3,"status":"failed","reason":"disk \"full\""})",
                   to_ns(2.0), out);
  const json j = json::parse(out);
  EXPECT_EQ(j["level"], static_cast<int>(LogLevel::kError));
  EXPECT_EQ(j["message"], "trial: trial_id=3 status=failed reason=disk \"full\"");
  EXPECT_EQ(j["name"], "softarm");
  EXPECT_EQ(j["timestamp"]["sec"], 2);
  out.clear();
  append_event_log("estimator", R"({"estimator":"rbfnn"})", 0, out);
  EXPECT_EQ(json::parse(out)["level"], static_cast<int>(LogLevel::kInfo));
  EXPECT_EQ(event_level("storage", "low"), LogLevel::kWarning);
  EXPECT_EQ(event_level("fault"), LogLevel::kError);
  out.clear();
  append_json_string(std::string("a\x01\n", 3), out);
  EXPECT_EQ(out, "\"a\\u0001\\n\"");
}

}  // namespace
}  // namespace softarm::server::foxglove
