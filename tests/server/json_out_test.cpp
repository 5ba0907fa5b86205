#include "server/json_out.hpp"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <limits>
#include <string>
#include <vector>

namespace softarm::server {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();

std::vector<std::string> keys(const Json& j) {
  std::vector<std::string> out;
  for (const auto& item : j.items()) out.push_back(item.key());
  return out;
}

control::RunMetrics sample_metrics() {
  control::RunMetrics m{};
  m.axis[0].final_error_m = 1e-4;
  m.axis[0].overshoot_pct = 2.5;
  m.axis[0].rise_time_s = 3.0;
  m.axis[0].settling_time_s = 12.0;
  m.axis[0].rmse_m = 0.05;
  m.axis[0].iae_m_s = 0.7;
  m.axis[0].regulated = true;
  for (std::size_t i = 1; i < 3; ++i) {
    m.axis[i].final_error_m = kNaN;
    m.axis[i].overshoot_pct = kNaN;
    m.axis[i].rise_time_s = kNaN;
    m.axis[i].settling_time_s = kNaN;
    m.axis[i].rmse_m = kNaN;
    m.axis[i].iae_m_s = kNaN;
    m.axis[i].regulated = false;
  }
  m.samples = 150000;
  m.effort_u2_s = 42.0;
  return m;
}

TEST(NumberOrNull, NonFiniteIsNull) {
  EXPECT_TRUE(number_or_null(kNaN).is_null());
  EXPECT_TRUE(number_or_null(kInf).is_null());
  EXPECT_TRUE(number_or_null(-kInf).is_null());
  EXPECT_EQ(number_or_null(-0.25).get<double>(), -0.25);
}

TEST(MetricsJson, KeysAndOrderAsSpec) {
  const Json j = metrics_to_json(sample_metrics(), 3, 150.0, 0.1);
  EXPECT_EQ(keys(j), (std::vector<std::string>{"x", "y", "z", "samples", "dropped_samples", "sim_time_s", "wall_time_s",
                                               "realtime_factor", "effort_u2_s"}));
  const std::vector<std::string> axis_keys = {"final_error_m",   "overshoot_pct", "rise_time_s",
                                              "settling_time_s", "rmse_m",        "iae_m_s"};
  for (const char* axis : {"x", "y", "z"}) EXPECT_EQ(keys(j.at(axis)), axis_keys) << axis;
  EXPECT_EQ(j["samples"].get<std::int64_t>(), 150000);
  EXPECT_EQ(j["dropped_samples"].get<std::int64_t>(), 3);
  EXPECT_EQ(j["sim_time_s"].get<double>(), 150.0);
  EXPECT_DOUBLE_EQ(j["realtime_factor"].get<double>(), 1500.0);
  EXPECT_EQ(j["x"]["overshoot_pct"].get<double>(), 2.5);
}

TEST(MetricsJson, NanBecomesNullOnOneLine) {
  const std::string line = metrics_json(sample_metrics(), 0, 1.0, 0.0);
  EXPECT_EQ(line.find('\n'), std::string::npos);
  EXPECT_EQ(line.find("nan"), std::string::npos);
  EXPECT_EQ(line.find("NaN"), std::string::npos);
  const Json j = Json::parse(line);
  for (const char* axis : {"y", "z"}) {
    for (const auto& item : j.at(axis).items()) EXPECT_TRUE(item.value().is_null()) << axis << "." << item.key();
  }
  EXPECT_TRUE(j["realtime_factor"].is_null()) << "no wall time, no factor";
  EXPECT_THAT(line, ::testing::StartsWith(R"({"x":{"final_error_m":0.0001,"overshoot_pct":2.5,)"));
  EXPECT_THAT(line, ::testing::HasSubstr(R"("y":{"final_error_m":null,"overshoot_pct":null,)"));
}

control::StabilityReport sample_report() {
  control::StabilityReport r;
  control::Inequality a;
  a.id = "23a";
  a.expression = "alpha^2 - 4 alpha + 1 + 1/(km R) < 0";
  a.lhs = -1.0;
  a.rhs = 0.0;
  a.margin = 1.0;
  a.holds = true;
  a.gating = true;
  a.note = "fine";
  control::Inequality b = a;
  b.id = "23b";
  b.lhs = kNaN;
  b.margin = kNaN;
  b.holds = false;
  b.note = "what to change";
  r.inequalities = {a, b};
  r.alpha_interval_exists = false;
  r.alpha_min = kNaN;
  r.alpha_max = kNaN;
  r.ok = false;
  return r;
}

TEST(StabilityReportJson, FieldsByNameAndNanNull) {
  const Json j = Json::parse(stability_report_json(sample_report()));
  EXPECT_EQ(keys(j),
            (std::vector<std::string>{"ok", "alpha_interval_exists", "alpha_min", "alpha_max", "inequalities"}));
  EXPECT_FALSE(j["ok"].get<bool>());
  EXPECT_TRUE(j["alpha_min"].is_null());
  EXPECT_TRUE(j["alpha_max"].is_null());
  ASSERT_EQ(j["inequalities"].size(), 2u);
  const Json& first = j["inequalities"][0];
  EXPECT_EQ(keys(first),
            (std::vector<std::string>{"id", "expression", "lhs", "rhs", "margin", "holds", "gating", "note"}));
  EXPECT_EQ(first["id"], "23a");
  EXPECT_EQ(first["lhs"].get<double>(), -1.0);
  EXPECT_TRUE(first["holds"].get<bool>());
  const Json& second = j["inequalities"][1];
  EXPECT_TRUE(second["lhs"].is_null());
  EXPECT_TRUE(second["margin"].is_null());
  EXPECT_FALSE(second["holds"].get<bool>());
  EXPECT_EQ(second["note"], "what to change");
}

TEST(StabilityReportJson, RealReportOfThePaperGainsIsOk) {
  const control::Gains paper{.kp = 0.2, .km = 10.0, .kv = 10.0, .alpha = 1.0, .ki = 5.0};
  const control::ModelParams model{};
  const Json j = stability_report_to_json(control::stability_report(paper, model, 0.3, 0.1));
  EXPECT_TRUE(j["ok"].get<bool>());
  EXPECT_TRUE(j["alpha_interval_exists"].get<bool>());
  EXPECT_LT(j["alpha_min"].get<double>(), 1.0);
  EXPECT_GT(j["alpha_max"].get<double>(), 1.0);
}

TEST(StabilityReportTable, NamesFailures) {
  const std::string table = stability_report_table(sample_report());
  EXPECT_THAT(table, ::testing::HasSubstr("23b"));
  EXPECT_THAT(table, ::testing::HasSubstr("what to change"));
  EXPECT_THAT(table, ::testing::HasSubstr("FAILED: 23b"));
  EXPECT_THAT(table, ::testing::HasSubstr("admissible alpha: none"));
}

TEST(GainsJson, Order) {
  const Json j = gains_to_json(control::Gains{});
  EXPECT_EQ(keys(j), (std::vector<std::string>{"kp", "km", "kv", "alpha", "ki"}));
}

}  // namespace
}  // namespace softarm::server
