// The API behind the transport, on the simulated plant sped up, with a real SQLite file: a lab's
// session without the network: trials with each estimator, targets, refusals, e-stop, downloads.
#include "server/app.hpp"

#include <gtest/gtest.h>

#include <opencv2/imgcodecs.hpp>

#include <atomic>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <sstream>
#include <thread>

#include "control/presets.hpp"
#include "tests/closed_loop/reach_support.hpp"
#include "tests/server/prometheus_check.hpp"
#include "tests/temp_dir.hpp"

namespace softarm::server {
namespace {

using namespace std::chrono_literals;

struct TempDir : testing::TempDir {
  TempDir() : testing::TempDir("softarm-app"), path(testing::TempDir::path()) {}
  std::filesystem::path path;
};

Json wait_for_trial_end(App& app, std::int64_t id, std::chrono::seconds timeout) {
  const auto end = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < end) {
    const ApiResult r = app.get_trial(id);
    if (r.status == 200 && r.body["status"] != "running") return r.body;
    std::this_thread::sleep_for(20ms);
  }
  return Json();
}

// The loop takes commands at its next tick: wait for the state to show it.
bool wait_for_mode(App& app, const std::string& mode, std::chrono::seconds timeout) {
  const auto end = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < end) {
    if (app.state()["mode"] == mode) return true;
    std::this_thread::sleep_for(5ms);
  }
  return false;
}

TEST(App, TrialWithEachEstimatorIsStoredWithEverySampleAndMetrics) {
  TempDir dir;
  App app(AppOptions{"fma-1", "sim", dir.path / "t.db", 10.0, 50, {}});
  const control::Preset preset = *control::find_preset("fma-1");
  const control::Vec3 target = testing::model_tip(preset, 0.7, 0.3);
  for (auto estimator : {control::EstimatorKind::kIntegral, control::EstimatorKind::kRbfnn}) {
    TrialRequest request;
    request.name = std::string("step ") + control::to_string(estimator);
    request.estimator = estimator;
    request.target_m = target;
    request.duration_s = 8.0;
    const ApiResult started = app.post_trial(request);
    ASSERT_EQ(started.status, 201) << started.body.dump();
    const std::int64_t id = started.body["id"];
    // a second trial while one runs: 409
    EXPECT_EQ(app.post_trial(request).status, 409);
    const Json trial = wait_for_trial_end(app, id, 20s);
    ASSERT_FALSE(trial.is_null());
    EXPECT_EQ(trial["status"], "completed");
    EXPECT_EQ(trial["samples"], 8000);
    const Json metrics =
        trial["metrics"].is_string() ? Json::parse(trial["metrics"].get<std::string>()) : trial["metrics"];
    ASSERT_TRUE(metrics.contains("x")) << trial.dump();
    EXPECT_LT(metrics["x"]["final_error_m"].get<double>(), 1e-3);
    // Plant time from the samples' own t_s: on the simulated plant one period per sample.
    EXPECT_NEAR(metrics["sim_time_s"].get<double>(), 8.0, 1e-9);
    EXPECT_TRUE(metrics["y"]["final_error_m"].is_null());
    // CSV: every sample, seq without gaps
    std::string csv;
    const ApiResult exported = app.export_samples(id, "csv", [&](std::string_view chunk) {
      csv.append(chunk);
      return true;
    });
    ASSERT_EQ(exported.status, 200);
    std::istringstream lines(csv);
    std::string line;
    std::getline(lines, line);
    EXPECT_EQ(line.rfind("seq,t_s,mode,estimator,tip_x_m", 0), 0u);
    std::int64_t expect = 0;
    while (std::getline(lines, line)) {
      ASSERT_EQ(std::stoll(line.substr(0, line.find(','))), expect) << "gap in seq";
      ++expect;
    }
    EXPECT_EQ(expect, 8000);
    // A client that goes away after the first chunk stops the download without an error.
    int chunks = 0;
    EXPECT_EQ(app.export_samples(id, "csv", [&](std::string_view) { return ++chunks < 1; }).status, 200);
    EXPECT_EQ(chunks, 1);
  }
  EXPECT_EQ(app.list_trials({}).body["trials"].size(), 2u);
  // the figure of one trial and the comparison of both decode as PNGs of the asked size
  std::string png;
  ASSERT_EQ(app.plot_png(1, {{"width", "800"}, {"height", "600"}}, png).status, 200);
  cv::Mat image = cv::imdecode(std::vector<std::uint8_t>(png.begin(), png.end()), cv::IMREAD_COLOR);
  EXPECT_EQ(image.cols, 800);
  EXPECT_EQ(image.rows, 600);
  ASSERT_EQ(app.plot_png(1, {{"compare", "2"}, {"signals", "tip,u,pressure"}}, png).status, 200);
  image = cv::imdecode(std::vector<std::uint8_t>(png.begin(), png.end()), cv::IMREAD_COLOR);
  EXPECT_EQ(image.cols, 1200);
  EXPECT_EQ(app.plot_png(1, {{"signals", "nonsense"}}, png).status, 422);
  // The numbers of the query are whole numbers, nothing else: not read as far as they parse.
  for (const char* width : {"800px", "8e2", "0x320", "+800", " 800", "800.0", ""})
    EXPECT_EQ(app.plot_png(1, {{"width", width}}, png).status, 422) << "width=" << width;
  EXPECT_EQ(app.plot_png(1, {{"compare", "2x"}}, png).status, 422);
  EXPECT_EQ(app.plot_png(99, {}, png).status, 404);
}

TEST(App, LongTrialsKeepADecimatedCopyForTheirFigure) {
  TempDir dir;
  AppOptions options{"fma-1", "sim", dir.path / "t.db", 10.0, 50, {}};
  options.plot_summary_min_samples = 1500;  // "long" for the test: a 2 s trial has 2000 samples
  App app(options);
  TrialRequest request;
  request.name = "long enough";
  request.target_m = testing::model_tip(*control::find_preset("fma-1"), 0.6, 0.2);
  request.duration_s = 2.0;
  const ApiResult started = app.post_trial(request);
  ASSERT_EQ(started.status, 201) << started.body.dump();
  const std::int64_t id = started.body["id"];
  ASSERT_FALSE(wait_for_trial_end(app, id, 20s).is_null());
  // A trial that shows as ended has its copy stored and makes way for the next one at once.
  EXPECT_TRUE(db::Database(dir.path / "t.db").trial_blob(id, "plot_summary"));
  request.duration_s = 1.0;  // 1000 samples: no copy
  const ApiResult started_short = app.post_trial(request);
  ASSERT_EQ(started_short.status, 201) << started_short.body.dump();
  const std::int64_t short_id = started_short.body["id"];
  ASSERT_FALSE(wait_for_trial_end(app, short_id, 20s).is_null());
  db::Database db(dir.path / "t.db");
  const auto bytes = db.trial_blob(id, "plot_summary");
  ASSERT_TRUE(bytes);
  const std::optional<PlotAccumulator> summary = PlotAccumulator::from_bytes(*bytes);
  ASSERT_TRUE(summary);
  EXPECT_EQ(summary->samples(), 2000);
  // Built as the samples committed, in a range that doubled: between one and two figure widths.
  EXPECT_GE(summary->columns(), kPlotSummaryColumns);
  EXPECT_LE(summary->columns(), 2 * kPlotSummaryColumns);
  EXPECT_NEAR(summary->t1_s() - summary->t0_s(), 2.0, 2.0 * 2.0 / summary->columns());
  EXPECT_FALSE(db.trial_blob(short_id, "plot_summary"));
  // The figure from the copy, one wider than the copy (read from the samples), and a comparison
  // of a long and a short trial all decode.
  for (const std::map<std::string, std::string>& query :
       {std::map<std::string, std::string>{}, {{"width", "2400"}}, {{"compare", std::to_string(short_id)}}}) {
    std::string png;
    ASSERT_EQ(app.plot_png(id, query, png).status, 200);
    EXPECT_FALSE(cv::imdecode(std::vector<std::uint8_t>(png.begin(), png.end()), cv::IMREAD_COLOR).empty());
  }
}

// PUT /api/gains from several clients at once, each its own gain: none is lost (the merge, the
// command to the loop and the record are one step), and the config ends with every last value.
TEST(App, ConcurrentGainChangesAreAllKept) {
  TempDir dir;
  App app(AppOptions{"fma-1", "sim", dir.path / "t.db", 1.0, 50, {}});
  const std::vector<std::string> names = {"kp", "km", "kv", "alpha", "ki"};
  constexpr int kRounds = 400;
  std::vector<std::thread> clients;
  std::atomic<int> refused{0};
  for (std::size_t g = 0; g < names.size(); ++g) {
    clients.emplace_back([&, g] {
      for (int r = 1; r <= kRounds; ++r) {
        GainsRequest request;
        request.gains = {{names[g], 1.0 + 0.001 * r + static_cast<double>(g)}};
        request.force = true;
        if (app.put_gains(request).status != 200) refused.fetch_add(1);
      }
    });
  }
  for (std::thread& t : clients) t.join();
  EXPECT_EQ(refused.load(), 0);
  const Json gains = app.config()["gains"];
  for (std::size_t g = 0; g < names.size(); ++g)
    EXPECT_DOUBLE_EQ(gains[names[g]].get<double>(), 1.0 + 0.001 * kRounds + static_cast<double>(g))
        << names[g] << " in " << gains.dump();
}

// /api/config names the gains in the order the dashboard lists them, and names exactly the
// gains it reports.
TEST(App, ConfigNamesEveryGainItReports) {
  TempDir dir;
  App app(AppOptions{"paper-sim", "sim", dir.path / "t.db", 4.0, 50, {}});
  const Json config = app.config();
  EXPECT_EQ(config["gain_names"], (Json{"kp", "km", "kv", "alpha", "ki"}));
  ASSERT_EQ(config["gains"].size(), config["gain_names"].size());
  for (const Json& name : config["gain_names"]) EXPECT_TRUE(config["gains"].contains(name.get<std::string>())) << name;
}

TEST(App, MetricsGiveTheLoopPeriodHistogramWithItsSum) {
  TempDir dir;
  App app(AppOptions{"paper-sim", "sim", dir.path / "t.db", 4.0, 50, {}});
  ASSERT_TRUE(wait_for_mode(app, "idle", 5s));
  std::this_thread::sleep_for(300ms);  // some periods to count
  const std::string text = app.metrics_text();
  const auto value_of = [&](const std::string& name) {
    const std::size_t at = text.find("\n" + name + " ");
    EXPECT_NE(at, std::string::npos) << name << " missing in\n" << text;
    return at == std::string::npos ? 0.0 : std::stod(text.substr(at + name.size() + 2));
  };
  const double count = value_of("softarm_loop_period_seconds_count");
  const double sum = value_of("softarm_loop_period_seconds_sum");
  ASSERT_GT(count, 100.0);
  // Sim time, like the buckets: the mean period is the preset's 1 ms (4x faster on the wall
  // clock), more only by what a loaded machine costs.
  EXPECT_GT(sum / count, 0.9e-3);
  EXPECT_LT(sum / count, 3e-3);
  EXPECT_EQ(value_of("softarm_loop_events_dropped_total"), 0.0);
  EXPECT_EQ(prometheus_problems(text), "") << text;
}

TEST(App, RefusesBadTargetsAndUnstableGainsUnlessForced) {
  TempDir dir;
  App app(AppOptions{"fma-2", "sim", dir.path / "t.db", 1.0, 50, {}});
  const ApiResult far = app.post_target(TargetRequest{control::Vec3(0.5, 0.5, 0.5), std::nullopt});
  EXPECT_EQ(far.status, 422);
  EXPECT_EQ(far.body["error"]["code"], "unreachable");
  EXPECT_EQ(far.body["error"]["nearest_m"].size(), 3u);
  GainsRequest unstable;
  unstable.gains = {{"km", 1.0}};  // km R = 0.03 <= 1/3: (23a) fails
  const ApiResult refused = app.put_gains(unstable);
  EXPECT_EQ(refused.status, 422);
  EXPECT_EQ(refused.body["error"]["code"], "unstable_gains");
  EXPECT_FALSE(refused.body["error"]["report"]["ok"].get<bool>());
  unstable.force = true;
  EXPECT_EQ(app.put_gains(unstable).status, 200);
  EXPECT_EQ(app.config()["gains"]["km"], 1.0);
  EXPECT_EQ(app.get_trial(12345).status, 404);
  EXPECT_EQ(app.stop_trial(12345).status, 404);
  // The dry run refuses what PUT refuses (it answered 200 for kp = -1).
  for (const double bad : {-1.0, 0.0, std::nan("")}) {
    GainsRequest proposed;
    proposed.gains = {{"kp", bad}};
    EXPECT_EQ(app.stability_of(proposed).status, 422) << bad;
  }
}

TEST(App, TheRbfnnSetSwitchesAtRunTimeAndTrialsRecordIt) {
  TempDir dir;
  // Before the App: its event thread may still call the listener while it shuts down.
  std::vector<Json> events;
  std::mutex m;
  App app(AppOptions{"fma-1", "sim", dir.path / "t.db", 4.0, 50, {}});
  const control::Preset preset = *control::find_preset("fma-1");
  app.on_event([&](const Json& e) {
    std::lock_guard lock(m);
    events.push_back(e);
  });
  EXPECT_EQ(app.config()["rbfnn"]["set"], "default");
  const ApiResult switched = app.put_estimator(EstimatorRequest{control::EstimatorKind::kRbfnn, "paper", std::nullopt});
  ASSERT_EQ(switched.status, 200) << switched.body.dump();
  EXPECT_EQ(switched.body["rbfnn"], "paper");
  const Json config = app.config();
  EXPECT_EQ(config["estimator"], "rbfnn");
  EXPECT_EQ(config["rbfnn"]["set"], "paper");
  EXPECT_EQ(config["rbfnn"]["neurons"], preset.rbfnn_paper.neurons);
  {
    std::lock_guard lock(m);
    ASSERT_FALSE(events.empty());
    EXPECT_EQ(events.back()["event"], "estimator");
    EXPECT_EQ(events.back()["rbfnn"], "paper");
  }
  // A trial started now records the set it ran with; without "rbfnn" the set stays.
  TrialRequest request;
  request.name = "paper set";
  request.estimator = control::EstimatorKind::kRbfnn;
  request.target_m = testing::model_tip(preset, 0.7, 0.3);
  request.duration_s = 1.0;
  const ApiResult started = app.post_trial(request);
  ASSERT_EQ(started.status, 201);
  const Json trial = wait_for_trial_end(app, started.body["id"], 10s);
  ASSERT_FALSE(trial.is_null());
  const Json trial_config =
      trial["config"].is_string() ? Json::parse(trial["config"].get<std::string>()) : trial["config"];
  EXPECT_EQ(trial_config["rbfnn"], "paper") << trial.dump();
  EXPECT_EQ(
      app.put_estimator(EstimatorRequest{control::EstimatorKind::kIntegral, std::nullopt, std::nullopt}).body["rbfnn"],
      "paper");
  EXPECT_EQ(app.put_estimator(EstimatorRequest{control::EstimatorKind::kIntegral, "default", std::nullopt}).status,
            200);
  EXPECT_EQ(app.config()["rbfnn"]["set"], "default");
}

TEST(App, EstopVentsStopsTheTrialAndNeedsAReset) {
  TempDir dir;
  // Before the App: its event thread may still call the listener while it shuts down.
  std::vector<std::string> events;
  std::mutex m;
  App app(AppOptions{"fma-1", "sim", dir.path / "t.db", 2.0, 50, {}});
  app.on_event([&](const Json& e) {
    std::lock_guard lock(m);
    events.push_back(e["event"].get<std::string>());
  });
  TrialRequest request;
  request.name = "estop";
  request.target_m = testing::model_tip(*control::find_preset("fma-1"), 0.9, 0.0);
  const ApiResult started = app.post_trial(request);
  ASSERT_EQ(started.status, 201);
  std::this_thread::sleep_for(300ms);
  EXPECT_EQ(app.post_estop().status, 200);
  const Json trial = wait_for_trial_end(app, started.body["id"], 5s);
  EXPECT_EQ(trial["status"], "estop");
  EXPECT_TRUE(wait_for_mode(app, "estop", 2s));
  const Json state = app.state();
  for (const auto& p : state["segments"][0]["pressure_kpa"]) EXPECT_EQ(p.get<double>(), 0.0);
  EXPECT_EQ(app.post_trial(request).status, 409);
  EXPECT_EQ(app.post_estop_reset().status, 200);
  EXPECT_TRUE(wait_for_mode(app, "idle", 2s));
  std::lock_guard lock(m);
  EXPECT_NE(std::find(events.begin(), events.end(), "estop"), events.end());
  EXPECT_NE(std::find(events.begin(), events.end(), "trial"), events.end());
}

TEST(App, StoppingATrialComputesItsMetricsAndCrashRecoveryAbortsRunningOnes) {
  TempDir dir;
  const auto db = dir.path / "t.db";
  {
    App app(AppOptions{"paper-sim", "sim", db, 5.0, 50, {}});
    TrialRequest request;
    request.name = "stopped";
    request.target_m = control::Vec3(0.3, 0.0, 0.0);
    const ApiResult started = app.post_trial(request);
    ASSERT_EQ(started.status, 201);
    std::this_thread::sleep_for(200ms);
    const ApiResult stopped = app.stop_trial(started.body["id"]);
    ASSERT_EQ(stopped.status, 200) << stopped.body.dump();
    EXPECT_EQ(stopped.body["status"], "stopped");
    EXPECT_GT(stopped.body["samples"].get<std::int64_t>(), 100);
    EXPECT_EQ(app.stop_trial(started.body["id"]).status, 409);
  }
  {
    // a trial left running (as after SIGKILL) becomes aborted at the next start
    db::Database raw(db);
    db::TrialInfo info;
    info.name = "crashed";
    info.preset = "paper-sim";
    raw.create_trial(info);
  }
  App app(AppOptions{"paper-sim", "sim", db, 5.0, 50, {}});
  const Json trials = app.list_trials({}).body["trials"];
  ASSERT_EQ(trials.size(), 2u);
  EXPECT_EQ(trials[1]["status"], "aborted");
}

}  // namespace
}  // namespace softarm::server
