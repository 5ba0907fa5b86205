#include "server/requests.hpp"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <limits>
#include <string>

namespace softarm::server {
namespace {

using ::testing::AllOf;
using ::testing::HasSubstr;

Json body(std::string_view text) {
  Parsed<Json> json = parse_json(text);
  EXPECT_TRUE(json.ok()) << text;
  return json.ok() ? json.value() : Json();
}

std::string code(const ApiResult& result) { return result.body["error"]["code"].get<std::string>(); }
std::string message(const ApiResult& result) { return result.body["error"]["message"].get<std::string>(); }

TEST(ParseJson, MalformedTextIsBadJson) {
  for (const char* text : {"", "{", "{\"kp\":}", "[1,2", "nul", "{\"a\":1}x", "{'a':1}"}) {
    const Parsed<Json> json = parse_json(text);
    ASSERT_FALSE(json.ok()) << text;
    EXPECT_EQ(json.error().status, 400) << text;
    EXPECT_EQ(code(json.error()), "bad_json") << text;
  }
}

TEST(ParseJson, NumberBeyondDoubleIsInvalidValue) {
  // JSON has no NaN or infinity; 1e999 is the closest a client can send.
  const Parsed<Json> json = parse_json(R"({"target_m":[1e999,0,0]})");
  ASSERT_FALSE(json.ok());
  EXPECT_EQ(json.error().status, 422);
  EXPECT_EQ(code(json.error()), "invalid_value");
}

TEST(ParseJson, DeepNestingIsRefused) {
  const std::string deep = std::string(100, '[') + std::string(100, ']');
  const Parsed<Json> json = parse_json(deep);
  ASSERT_FALSE(json.ok());
  EXPECT_EQ(code(json.error()), "bad_json");
  // Brackets inside strings do not count.
  EXPECT_TRUE(parse_json("{\"name\":\"" + std::string(100, '[') + "\"}").ok());
}

TEST(GainsRequest, AcceptsAnySubsetAndForce) {
  const Parsed<GainsRequest> request = parse_gains_request(body(R"({"kp":0.2,"ki":5,"force":true})"));
  ASSERT_TRUE(request.ok());
  EXPECT_EQ(request.value().gains.size(), 2u);
  EXPECT_DOUBLE_EQ(request.value().gains.at("kp"), 0.2);
  EXPECT_DOUBLE_EQ(request.value().gains.at("ki"), 5.0);
  EXPECT_TRUE(request.value().force);
  const Parsed<GainsRequest> all = parse_gains_request(body(R"({"kp":1,"km":2,"kv":3,"alpha":4,"ki":5})"));
  ASSERT_TRUE(all.ok());
  EXPECT_EQ(all.value().gains.size(), 5u);
  EXPECT_FALSE(all.value().force);
}

TEST(GainsRequest, TakesKIAsSpecSpellsIt) {
  const Parsed<GainsRequest> request = parse_gains_request(body(R"({"kI":7})"));
  ASSERT_TRUE(request.ok());
  EXPECT_EQ(request.value().gains, (std::map<std::string, double>{{"ki", 7.0}}));
  const Parsed<GainsRequest> both = parse_gains_request(body(R"({"kI":7,"ki":8})"));
  ASSERT_FALSE(both.ok());
  EXPECT_EQ(both.error().status, 400);
  EXPECT_EQ(gain_name("kI"), "ki");
  EXPECT_EQ(gain_name("KI"), std::nullopt);
}

TEST(GainsRequest, NamesEveryUnknownField) {
  const Parsed<GainsRequest> request = parse_gains_request(body(R"({"kp":1,"Kp":2,"gain_x":3})"));
  ASSERT_FALSE(request.ok());
  EXPECT_EQ(request.error().status, 400);
  EXPECT_EQ(code(request.error()), "bad_request");
  EXPECT_THAT(message(request.error()), HasSubstr("\"Kp\""));
  EXPECT_THAT(message(request.error()), HasSubstr("\"gain_x\""));
  EXPECT_EQ(request.error().body["error"]["fields"], Json::parse(R"(["Kp","gain_x"])"));
}

TEST(GainsRequest, WrongTypesAreBadRequestAndBadNumbersInvalid) {
  EXPECT_EQ(parse_gains_request(body(R"({"kp":"0.2"})")).error().status, 400);
  EXPECT_EQ(parse_gains_request(body(R"({"kp":"NaN"})")).error().status, 400);
  EXPECT_EQ(parse_gains_request(body(R"({"kp":1,"force":"yes"})")).error().status, 400);
  EXPECT_EQ(parse_gains_request(body(R"({})")).error().status, 400);
  EXPECT_EQ(parse_gains_request(body(R"([1,2])")).error().status, 400);
  const Parsed<GainsRequest> zero = parse_gains_request(body(R"({"kv":0})"));
  ASSERT_FALSE(zero.ok());
  EXPECT_EQ(zero.error().status, 422);
  EXPECT_EQ(code(zero.error()), "invalid_value");
  EXPECT_EQ(zero.error().body["error"]["field"], "kv");
  EXPECT_EQ(parse_gains_request(body(R"({"alpha":-1})")).error().status, 422);
  // A Json built in code can hold NaN; it is refused too.
  Json nan = Json::object();
  nan["kp"] = std::numeric_limits<double>::quiet_NaN();
  EXPECT_EQ(parse_gains_request(nan).error().status, 422);
}

TEST(EstimatorRequest, KnownNamesOnly) {
  const Parsed<EstimatorRequest> rbfnn = parse_estimator_request(body(R"({"estimator":"rbfnn","rbfnn":"paper"})"));
  ASSERT_TRUE(rbfnn.ok());
  EXPECT_EQ(rbfnn.value().estimator, control::EstimatorKind::kRbfnn);
  EXPECT_EQ(rbfnn.value().rbfnn, "paper");
  const Parsed<EstimatorRequest> integral = parse_estimator_request(body(R"({"estimator":"integral"})"));
  ASSERT_TRUE(integral.ok());
  EXPECT_EQ(integral.value().estimator, control::EstimatorKind::kIntegral);
  EXPECT_FALSE(integral.value().rbfnn.has_value());
  for (const control::EstimatorKind kind : control::kEstimatorKinds) {
    const Parsed<EstimatorRequest> named = parse_estimator_request(
        body(std::string(R"({"estimator":")") + control::to_string(kind) + R"(","rbfnn":"default"})"));
    ASSERT_TRUE(named.ok()) << control::to_string(kind);
    EXPECT_EQ(named.value().estimator, kind);
    EXPECT_EQ(named.value().rbfnn, "default");
  }
  const Parsed<EstimatorRequest> unknown = parse_estimator_request(body(R"({"estimator":"kalman"})"));
  EXPECT_EQ(unknown.error().status, 422);
  EXPECT_EQ(unknown.error().body["error"]["field"], "estimator");
  EXPECT_THAT(unknown.error().body.dump(),
              AllOf(HasSubstr("integral"), HasSubstr("rbfnn,"), HasSubstr("rbfnn-residual"), HasSubstr("rbfnn-joint")));
  EXPECT_EQ(parse_estimator_request(body(R"({"estimator":"rbfnn","rbfnn":"fast"})")).error().status, 422);
  EXPECT_EQ(parse_estimator_request(body(R"({"estimator":1})")).error().status, 400);
  EXPECT_EQ(parse_estimator_request(body(R"({})")).error().status, 400);
}

// "shaping" (reference shaping, issue 11) beside "anti_windup": a bool or left out (kept), in the
// HTTP body and the WebSocket message alike.
TEST(EstimatorRequest, ShapingIsAnOptionalBool) {
  const Parsed<EstimatorRequest> on = parse_estimator_request(body(R"({"estimator":"integral","shaping":true})"));
  ASSERT_TRUE(on.ok());
  EXPECT_EQ(on.value().shaping, true);
  const Parsed<EstimatorRequest> off = parse_estimator_request(body(R"({"estimator":"rbfnn","shaping":false})"));
  ASSERT_TRUE(off.ok());
  EXPECT_EQ(off.value().shaping, false);
  EXPECT_FALSE(parse_estimator_request(body(R"({"estimator":"integral"})")).value().shaping.has_value());
  for (const char* bad : {R"("on")", "1", "[true]"}) {
    const Parsed<EstimatorRequest> refused =
        parse_estimator_request(body(std::string(R"({"estimator":"integral","shaping":)") + bad + "}"));
    ASSERT_FALSE(refused.ok()) << bad;
    EXPECT_EQ(refused.error().status, 400) << bad;
    EXPECT_NE(refused.error().body.dump().find("shaping"), std::string::npos);
  }
  const Parsed<ClientMessage> ws =
      parse_client_message(body(R"({"type":"estimator","id":3,"estimator":"integral","shaping":false})"));
  ASSERT_TRUE(ws.ok());
  EXPECT_EQ(ws.value().estimator.shaping, false);
  EXPECT_EQ(parse_client_message(body(R"({"type":"estimator","estimator":"integral","shaping":"no"})")).error().status,
            400);
}

TEST(TargetRequest, ThreeFiniteNumbers) {
  const Parsed<TargetRequest> ok = parse_target_request(body(R"({"target_m":[0.01,-0.02,0.03]})"));
  ASSERT_TRUE(ok.ok());
  EXPECT_DOUBLE_EQ(ok.value().target_m.y(), -0.02);
  for (const char* text : {R"({"target_m":[1,2]})", R"({"target_m":[1,2,3,4]})", R"({"target_m":[1,"2",3]})",
                           R"({"target_m":"0,0,0"})", R"({"target_m":null})", R"({})", R"({"target":[0,0,0]})"}) {
    const Parsed<TargetRequest> bad = parse_target_request(body(text));
    ASSERT_FALSE(bad.ok()) << text;
    EXPECT_EQ(bad.error().status, 400) << text;
  }
  Json inf = Json::parse(R"({"target_m":[0,0,0]})");
  inf["target_m"][1] = std::numeric_limits<double>::infinity();
  EXPECT_EQ(parse_target_request(inf).error().status, 422);
}

TEST(PathRequest, SineCircleAndWaypointsAsTheIssueSpellsThem) {
  const Parsed<TargetRequest> sine =
      parse_target_request(body(R"({"path":{"kind":"sine","axis":"x","amplitude_m":0.003,"period_s":10}})"));
  ASSERT_TRUE(sine.ok()) << sine.error().body.dump();
  ASSERT_TRUE(sine.value().path);
  EXPECT_EQ(sine.value().path->kind, control::PathKind::kSine);
  EXPECT_EQ(sine.value().path->axis, 0);
  EXPECT_DOUBLE_EQ(sine.value().path->amplitude_m, 0.003);
  EXPECT_DOUBLE_EQ(sine.value().path->period_s, 10.0);
  EXPECT_DOUBLE_EQ(sine.value().path->phase_rad, 0.0);
  EXPECT_FALSE(sine.value().path->center_m);

  const Parsed<PathRequest> circle = parse_path(
      body(R"({"kind":"circle","plane":"xz","radius_m":0.002,"period_s":8,"phase_rad":1.5,"center_m":[0.006,0,0]})"));
  ASSERT_TRUE(circle.ok()) << circle.error().body.dump();
  EXPECT_EQ(circle.value().axis, 0);
  EXPECT_EQ(circle.value().axis_b, 2);
  EXPECT_DOUBLE_EQ(circle.value().amplitude_m, 0.002);
  EXPECT_DOUBLE_EQ(circle.value().phase_rad, 1.5);
  EXPECT_DOUBLE_EQ(circle.value().center_m->x(), 0.006);

  const Parsed<PathRequest> way = parse_path(
      body(R"({"kind":"waypoints","points":[[0,0.005,0,0.003],[2,0.006,0,0.002]],"interpolation":"min-jerk"})"));
  ASSERT_TRUE(way.ok()) << way.error().body.dump();
  ASSERT_EQ(way.value().points.size(), 2u);
  EXPECT_DOUBLE_EQ(way.value().points[1].t_s, 2.0);
  EXPECT_DOUBLE_EQ(way.value().points[1].position_m.z(), 0.002);
  EXPECT_EQ(way.value().interpolation, control::Interpolation::kMinJerk);

  // What path_json writes, parse_path reads back to the same path.
  const control::Path built = make_path(circle.value(), control::Vec3::Zero());
  const Parsed<PathRequest> again = parse_path(path_json(built));
  ASSERT_TRUE(again.ok()) << again.error().body.dump();
  EXPECT_EQ(make_path(again.value(), control::Vec3::Ones()).at(1.3), built.at(1.3));
}

TEST(PathRequest, EveryBadFieldIsNamedInOneAnswer) {
  const Parsed<PathRequest> bad =
      parse_path(body(R"({"kind":"sine","axis":"w","amplitude_m":-1,"period_s":0,"phase_rad":"0","radius_m":1})"));
  ASSERT_FALSE(bad.ok());
  EXPECT_EQ(bad.error().status, 400);  // a wrong type and an unknown field among them
  const Json& fields = bad.error().body["error"]["fields"];
  for (const char* name : {"path.axis", "path.amplitude_m", "path.period_s", "path.phase_rad", "path.radius_m"}) {
    EXPECT_NE(std::find(fields.begin(), fields.end(), Json(name)), fields.end()) << name << " in " << fields.dump();
    EXPECT_THAT(message(bad.error()), HasSubstr(name));
  }
  // Only bad values: 422.
  const Parsed<PathRequest> values = parse_path(body(R"({"kind":"circle","plane":"xx","radius_m":-1,"period_s":-2})"));
  ASSERT_FALSE(values.ok());
  EXPECT_EQ(values.error().status, 422);
  EXPECT_EQ(code(values.error()), "invalid_value");
  EXPECT_EQ(values.error().body["error"]["fields"].size(), 3u);
  // Missing fields and kinds.
  EXPECT_THAT(message(parse_path(body(R"({"kind":"circle"})")).error()),
              AllOf(HasSubstr("path.plane"), HasSubstr("path.radius_m"), HasSubstr("path.period_s")));
  EXPECT_THAT(message(parse_path(body(R"({"axis":"x"})")).error()), HasSubstr("path.kind"));
  EXPECT_THAT(message(parse_path(body(R"({"kind":"spiral"})")).error()), HasSubstr("sine"));
  // Waypoints: each bad point by index.
  const Parsed<PathRequest> way = parse_path(
      body(R"({"kind":"waypoints","points":[[0,0,0,0],[0,1,1,1],[1,2,3],[-1,0,0,0]],"interpolation":"cubic"})"));
  ASSERT_FALSE(way.ok());
  EXPECT_THAT(message(way.error()), AllOf(HasSubstr("path.points[1]"), HasSubstr("path.points[2]"),
                                          HasSubstr("path.points[3]"), HasSubstr("path.interpolation")));
  EXPECT_FALSE(parse_path(body(R"({"kind":"waypoints","points":[]})")).ok());
  EXPECT_FALSE(parse_path(body(R"({"kind":"waypoints","points":[[0,0,0,0]],"center_m":[0,0,0]})")).ok());
  // A target is a point or a path, not both; the WebSocket message the same.
  EXPECT_EQ(parse_target_request(body(R"({"target_m":[0,0,0],"path":{"kind":"sine"}})")).error().status, 400);
  const Parsed<ClientMessage> ws = parse_client_message(
      body(R"({"type":"target","id":3,"path":{"kind":"circle","plane":"xz","radius_m":0.001,"period_s":5}})"));
  ASSERT_TRUE(ws.ok()) << ws.error().body.dump();
  ASSERT_TRUE(ws.value().target.path);
  EXPECT_EQ(ws.value().target.path->kind, control::PathKind::kCircle);
  const Parsed<TrialRequest> trial = parse_trial_request(body(
      R"({"name":"t","estimator":"integral","path":{"kind":"sine","axis":"z","amplitude_m":0.001,"period_s":5}})"));
  ASSERT_TRUE(trial.ok()) << trial.error().body.dump();
  EXPECT_EQ(trial.value().path->axis, 2);
}

TEST(TrialRequest, RequiredAndOptionalFields) {
  const Parsed<TrialRequest> minimal = parse_trial_request(body(R"({"name":"step 1","estimator":"integral"})"));
  ASSERT_TRUE(minimal.ok());
  EXPECT_EQ(minimal.value().name, "step 1");
  EXPECT_TRUE(minimal.value().reset);
  EXPECT_FALSE(minimal.value().target_m.has_value());
  EXPECT_FALSE(minimal.value().duration_s.has_value());

  const Parsed<TrialRequest> full = parse_trial_request(
      body(R"({"name":"fig3","estimator":"rbfnn","target_m":[0.5,0,0],"duration_s":150,"reset":false})"));
  ASSERT_TRUE(full.ok());
  EXPECT_EQ(full.value().estimator, control::EstimatorKind::kRbfnn);
  ASSERT_TRUE(full.value().target_m.has_value());
  EXPECT_DOUBLE_EQ(full.value().target_m->x(), 0.5);
  EXPECT_DOUBLE_EQ(*full.value().duration_s, 150.0);
  EXPECT_FALSE(full.value().reset);

  // null counts as absent for optional fields
  EXPECT_TRUE(parse_trial_request(body(R"({"name":"a","estimator":"integral","target_m":null})")).ok());
}

TEST(TrialRequest, LimitsAreChecked) {
  EXPECT_EQ(parse_trial_request(body(R"({"estimator":"integral"})")).error().status, 400);
  EXPECT_EQ(parse_trial_request(body(R"({"name":"a"})")).error().status, 400);
  EXPECT_EQ(parse_trial_request(body(R"({"name":"","estimator":"integral"})")).error().status, 422);
  EXPECT_EQ(parse_trial_request(body(R"({"name":"a\nb","estimator":"integral"})")).error().status, 422);
  const std::string ok_name(200, 'x');
  EXPECT_TRUE(parse_trial_request(body(R"({"name":")" + ok_name + R"(","estimator":"integral"})")).ok());
  const std::string long_name(201, 'x');
  EXPECT_EQ(parse_trial_request(body(R"({"name":")" + long_name + R"(","estimator":"integral"})")).error().status, 422);
  // 200 characters, 400 bytes: characters are counted, not bytes.
  std::string umlauts;
  for (int i = 0; i < 200; ++i) umlauts += "\xC3\xBC";
  EXPECT_TRUE(parse_trial_request(body(R"({"name":")" + umlauts + R"(","estimator":"integral"})")).ok());
  EXPECT_EQ(parse_trial_request(body(R"({"name":"a","estimator":"integral","duration_s":0})")).error().status, 422);
  EXPECT_EQ(parse_trial_request(body(R"({"name":"a","estimator":"integral","duration_s":86401})")).error().status, 422);
  EXPECT_TRUE(parse_trial_request(body(R"({"name":"a","estimator":"integral","duration_s":86400})")).ok());
  EXPECT_EQ(parse_trial_request(body(R"({"name":"a","estimator":"integral","reset":1})")).error().status, 400);
  const Parsed<TrialRequest> unknown =
      parse_trial_request(body(R"({"name":"a","estimator":"integral","preset":"fma-1"})"));
  ASSERT_FALSE(unknown.ok());
  EXPECT_THAT(message(unknown.error()), HasSubstr("\"preset\""));
}

TEST(DisturbanceRequest, ForceAndDurationBounded) {
  const Parsed<DisturbanceRequest> ok = parse_disturbance_request(body(R"({"force_n":[0.01,0,0],"duration_s":2})"));
  ASSERT_TRUE(ok.ok());
  EXPECT_DOUBLE_EQ(ok.value().force_n.x(), 0.01);
  EXPECT_DOUBLE_EQ(ok.value().duration_s, 2.0);
  EXPECT_TRUE(parse_disturbance_request(body(R"({"force_n":[0.6,0.8,0],"duration_s":60})")).ok());  // |F| = 1
  EXPECT_EQ(parse_disturbance_request(body(R"({"force_n":[0.8,0.8,0],"duration_s":1})")).error().status, 422);
  EXPECT_EQ(parse_disturbance_request(body(R"({"force_n":[0,0,0],"duration_s":61})")).error().status, 422);
  EXPECT_EQ(parse_disturbance_request(body(R"({"force_n":[0,0,0],"duration_s":-1})")).error().status, 422);
  EXPECT_EQ(parse_disturbance_request(body(R"({"force_n":[0,0,0]})")).error().status, 400);
  EXPECT_EQ(parse_disturbance_request(body(R"({"duration_s":1})")).error().status, 400);
}

TEST(TuneRequest, EveryFieldOptionalAndChecked) {
  const Parsed<TuneRequest> empty = parse_tune_request(body("{}"));
  ASSERT_TRUE(empty.ok());
  EXPECT_FALSE(empty.value().estimator);
  EXPECT_TRUE(empty.value().targets_m.empty());
  const Parsed<TuneRequest> full =
      parse_tune_request(body(R"({"estimator":"rbfnn","targets_m":[[0.1,0.2,0.3]],"budget":40,"duration_s":12})"));
  ASSERT_TRUE(full.ok());
  EXPECT_EQ(*full.value().estimator, control::EstimatorKind::kRbfnn);
  ASSERT_EQ(full.value().targets_m.size(), 1u);
  EXPECT_DOUBLE_EQ(full.value().targets_m[0].z(), 0.3);
  EXPECT_EQ(*full.value().budget_runs, 40);
  EXPECT_TRUE(parse_tune_request(body(R"({"plan":{"preset":"fma-1"}})")).ok());  // the plan is the Api's to check
  EXPECT_EQ(parse_tune_request(body(R"({"estimator":"kalman"})")).error().status, 422);
  EXPECT_EQ(parse_tune_request(body(R"({"budget":0})")).error().status, 422);
  EXPECT_EQ(parse_tune_request(body(R"({"budget":2.5})")).error().status, 422);
  EXPECT_EQ(parse_tune_request(body(R"({"budget":5001})")).error().status, 422);
  EXPECT_EQ(parse_tune_request(body(R"({"targets_m":[]})")).error().status, 422);
  EXPECT_EQ(parse_tune_request(body(R"({"targets_m":[[1,2]]})")).error().status, 400);
  EXPECT_EQ(parse_tune_request(body(R"({"plan":{},"targets_m":[[1,2,3]]})")).error().status, 400);
  EXPECT_EQ(parse_tune_request(body(R"({"plan":{},"duration_s":3})")).error().status, 400);
  EXPECT_EQ(parse_tune_request(body(R"({"duration_s":601})")).error().status, 422);
  EXPECT_EQ(parse_tune_request(body(R"({"gains":{}})")).error().status, 400);
}

TEST(EstimatorName, TheApiNamesOnly) {
  EXPECT_EQ(control::estimator_from_string("integral"), control::EstimatorKind::kIntegral);
  EXPECT_EQ(control::estimator_from_string("rbfnn"), control::EstimatorKind::kRbfnn);
  EXPECT_EQ(control::estimator_from_string("rbfnn-residual"), control::EstimatorKind::kRbfnnResidual);
  EXPECT_EQ(control::estimator_from_string("rbfnn-joint"), control::EstimatorKind::kRbfnnJoint);
  EXPECT_FALSE(control::estimator_from_string("Integral"));
  EXPECT_FALSE(control::estimator_from_string(""));
}

TEST(ClientMessage, EachTypeWithItsId) {
  const Parsed<ClientMessage> target = parse_client_message(body(R"({"type":"target","target_m":[1,2,3],"id":7})"));
  ASSERT_TRUE(target.ok());
  EXPECT_EQ(target.value().type, ClientMessageType::kTarget);
  EXPECT_EQ(target.value().id, 7);
  EXPECT_DOUBLE_EQ(target.value().target.target_m.z(), 3.0);

  const Parsed<ClientMessage> estimator =
      parse_client_message(body(R"({"type":"estimator","estimator":"rbfnn","rbfnn":"default","id":"e1"})"));
  ASSERT_TRUE(estimator.ok());
  EXPECT_EQ(estimator.value().type, ClientMessageType::kEstimator);
  EXPECT_EQ(estimator.value().id, "e1");
  EXPECT_EQ(estimator.value().estimator.estimator, control::EstimatorKind::kRbfnn);
  const Parsed<ClientMessage> joint = parse_client_message(body(R"({"type":"estimator","estimator":"rbfnn-joint"})"));
  ASSERT_TRUE(joint.ok());
  EXPECT_EQ(joint.value().estimator.estimator, control::EstimatorKind::kRbfnnJoint);

  for (const auto& [text, type] : {std::pair{R"({"type":"acquire"})", ClientMessageType::kAcquire},
                                   std::pair{R"({"type":"release","id":1})", ClientMessageType::kRelease},
                                   std::pair{R"({"type":"ping"})", ClientMessageType::kPing},
                                   std::pair{R"({"type":"estop","id":"s"})", ClientMessageType::kEstop}}) {
    const Parsed<ClientMessage> message = parse_client_message(body(text));
    ASSERT_TRUE(message.ok()) << text;
    EXPECT_EQ(message.value().type, type);
  }
  EXPECT_TRUE(parse_client_message(body(R"({"type":"ping"})")).value().id.is_null());
}

TEST(ClientMessage, ErrorsKeepTheIdToEcho) {
  const Json unknown_type = body(R"({"type":"dance","id":"x1"})");
  const Parsed<ClientMessage> parsed = parse_client_message(unknown_type);
  ASSERT_FALSE(parsed.ok());
  EXPECT_EQ(parsed.error().status, 400);
  EXPECT_EQ(client_message_id(unknown_type), "x1");

  const Json unknown_field = body(R"({"type":"ping","id":3,"extra":true})");
  const Parsed<ClientMessage> extra = parse_client_message(unknown_field);
  ASSERT_FALSE(extra.ok());
  EXPECT_THAT(message(extra.error()), HasSubstr("\"extra\""));
  EXPECT_EQ(client_message_id(unknown_field), 3);

  EXPECT_EQ(parse_client_message(body(R"({"type":"target","target_m":[0,0]})")).error().status, 400);
  EXPECT_EQ(parse_client_message(body(R"({"type":"ping","id":{"a":1}})")).error().status, 400);
  EXPECT_TRUE(client_message_id(body(R"({"type":"ping","id":{"a":1}})")).is_null());
  EXPECT_EQ(parse_client_message(body(R"({"id":1})")).error().status, 400);
  EXPECT_EQ(parse_client_message(body(R"("ping")")).error().status, 400);
  EXPECT_EQ(parse_client_message(body(R"({"type":"estop","force":true})")).error().status, 400);
}

TEST(Decimal, PlainDecimalNumbersOnly) {
  for (const auto& [text, value] : {std::pair{"0.2", 0.2}, std::pair{"-1", -1.0}, std::pair{"2e-3", 2e-3},
                                    std::pair{"10", 10.0}, std::pair{"1.5E+2", 150.0}, std::pair{"007", 7.0}}) {
    ASSERT_TRUE(parse_decimal(text).has_value()) << text;
    EXPECT_DOUBLE_EQ(*parse_decimal(text), value) << text;
  }
  // strtod takes every one of these.
  for (const char* text : {"0x10", "inf", "nan", "infinity", " 1", "1 ", "+1", "1.", ".5", "1e", "1e+", "--1", "", "-",
                           "1e999", "0.5px", "1,5"})
    EXPECT_FALSE(parse_decimal(text).has_value()) << text;
}

TEST(StabilityQuery, GainsAsDecimals) {
  const Parsed<GainsRequest> ok = parse_stability_query({{"kp", "0.3"}, {"kI", "2"}, {"token", "whatever"}});
  ASSERT_TRUE(ok.ok());
  EXPECT_DOUBLE_EQ(ok.value().gains.at("kp"), 0.3);
  EXPECT_DOUBLE_EQ(ok.value().gains.at("ki"), 2.0);
  EXPECT_EQ(ok.value().gains.size(), 2u);
  EXPECT_TRUE(parse_stability_query({}).value().gains.empty());
  const Parsed<GainsRequest> hex = parse_stability_query({{"kp", "0x10"}});
  ASSERT_FALSE(hex.ok());
  EXPECT_EQ(code(hex.error()), "invalid_value");
  EXPECT_THAT(message(hex.error()), HasSubstr("0x10"));
  EXPECT_EQ(parse_stability_query({{"gain", "1"}}).error().status, 400);
  EXPECT_EQ(parse_stability_query({{"ki", "1"}, {"kI", "1"}}).error().status, 400);
}

TEST(TrialPage, LimitAndBeforeAsStrictIntegers) {
  const Parsed<TrialPage> none = parse_trial_page({});
  ASSERT_TRUE(none.ok());
  EXPECT_EQ(none.value().limit, TrialPage::kDefaultLimit);
  EXPECT_FALSE(none.value().before.has_value());
  const Parsed<TrialPage> page = parse_trial_page({{"limit", "25"}, {"before", "1234"}});
  ASSERT_TRUE(page.ok());
  EXPECT_EQ(page.value().limit, 25);
  EXPECT_EQ(page.value().before, 1234);
  EXPECT_EQ(parse_trial_page({{"limit", "1000"}}).value().limit, 1000);
  for (const auto& [key, value] : {std::pair{"limit", "0"}, std::pair{"limit", "1001"}, std::pair{"before", "0"},
                                   std::pair{"limit", "9999999999999999999999"}}) {
    const Parsed<TrialPage> refused = parse_trial_page({{key, value}});
    ASSERT_FALSE(refused.ok()) << key << "=" << value;
    EXPECT_EQ(refused.error().status, 422) << key << "=" << value;
    EXPECT_EQ(refused.error().body["error"]["field"], key);
  }
  for (const auto& [key, value] :
       {std::pair{"limit", "-1"}, std::pair{"limit", "+5"}, std::pair{"limit", "5.0"}, std::pair{"limit", ""},
        std::pair{"before", "1e3"}, std::pair{"before", " 7"}, std::pair{"page", "1"}}) {
    const Parsed<TrialPage> refused = parse_trial_page({{key, value}});
    ASSERT_FALSE(refused.ok()) << key << "=" << value;
    EXPECT_EQ(refused.error().status, 400) << key << "=" << value;
  }
}

}  // namespace
}  // namespace softarm::server
