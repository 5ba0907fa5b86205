// End to end: the real `softarm` binary, run as a user would, in a temporary directory. Checks
// what a user sees: exit codes, the one JSON line of SPEC §6 on stdout, the CSV columns and rows,
// error messages on stderr, progress.
#include <fcntl.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include <opencv2/imgcodecs.hpp>

#include "db/database.hpp"
#include "tests/server/mcap_reader.hpp"

extern char** environ;

#ifndef SOFTARM_BIN
#error "SOFTARM_BIN (path of the softarm executable) must be defined by the build"
#endif

namespace softarm {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;
using ::testing::StartsWith;
using Json = nlohmann::json;

struct Outcome {
  int exit_code = -1;  // -1: killed by a signal or not started
  std::string out;
  std::string err;
};

std::string slurp(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

std::vector<std::string> split(const std::string& text, char sep) {
  std::vector<std::string> parts;
  std::string item;
  std::istringstream in(text);
  while (std::getline(in, item, sep)) parts.push_back(item);
  if (!text.empty() && text.back() == sep) parts.emplace_back();
  return parts;
}

std::vector<std::string> lines_of(const std::string& text) {
  std::vector<std::string> lines = split(text, '\n');
  if (!lines.empty() && lines.back().empty()) lines.pop_back();
  return lines;
}

class SimulateCli : public ::testing::Test {
 protected:
  void SetUp() override {
    std::string pattern = (fs::temp_directory_path() / "softarm_cli_XXXXXX").string();
    ASSERT_NE(mkdtemp(pattern.data()), nullptr) << "mkdtemp failed";
    dir_ = pattern;
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  // Runs softarm with args, stdin from /dev/null, stdout and stderr to files in the temp dir.
  Outcome run(const std::vector<std::string>& args) {
    const fs::path out_path = dir_ / "stdout.txt";
    const fs::path err_path = dir_ / "stderr.txt";
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_addopen(&actions, 0, "/dev/null", O_RDONLY, 0);
    posix_spawn_file_actions_addopen(&actions, 1, out_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    posix_spawn_file_actions_addopen(&actions, 2, err_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    std::vector<std::string> argv_strings = {SOFTARM_BIN};
    argv_strings.insert(argv_strings.end(), args.begin(), args.end());
    std::vector<char*> argv;
    for (std::string& a : argv_strings) argv.push_back(a.data());
    argv.push_back(nullptr);

    Outcome o;
    pid_t pid = 0;
    const int rc = posix_spawn(&pid, SOFTARM_BIN, &actions, nullptr, argv.data(), environ);
    posix_spawn_file_actions_destroy(&actions);
    if (rc != 0) {
      ADD_FAILURE() << "posix_spawn " << SOFTARM_BIN << " failed: " << rc;
      return o;
    }
    int status = 0;
    while (waitpid(pid, &status, 0) < 0) {
      if (errno != EINTR) {
        ADD_FAILURE() << "waitpid failed";
        return o;
      }
    }
    if (WIFEXITED(status)) o.exit_code = WEXITSTATUS(status);
    o.out = slurp(out_path);
    o.err = slurp(err_path);
    return o;
  }

  std::string path(const std::string& name) const { return (dir_ / name).string(); }

  fs::path dir_;
};

// SPEC §6 column list, written out here rather than taken from db::sample_columns.
std::vector<std::string> expected_columns(int fmas) {
  std::vector<std::string> c = {"seq",     "t_s",     "mode",       "estimator",  "tip_x_m",
                                "tip_y_m", "tip_z_m", "target_x_m", "target_y_m", "target_z_m"};
  const std::vector<std::string> fma1 = {"theta1_rad", "phi1_rad", "theta_hat1_rad", "phi_hat1_rad", "u1",
                                         "delta_hat1", "p11_kpa",  "p12_kpa",        "p13_kpa"};
  const std::vector<std::string> fma2 = {"theta2_rad", "phi2_rad", "theta_hat2_rad", "phi_hat2_rad", "u2",
                                         "delta_hat2", "p21_kpa",  "p22_kpa",        "p23_kpa"};
  c.insert(c.end(), fma1.begin(), fma1.end());
  if (fmas == 2) c.insert(c.end(), fma2.begin(), fma2.end());
  c.insert(c.end(), {"true_tip_x_m", "true_tip_y_m", "true_tip_z_m"});
  return c;
}

const char* const kAxisKeys[] = {"final_error_m",   "overshoot_pct", "rise_time_s",
                                 "settling_time_s", "rmse_m",        "iae_m_s"};

TEST_F(SimulateCli, PaperSimRunPrintsOneMetricsLineAndWritesEverySample) {
  const std::string csv_path = path("run.csv");
  const Outcome o = run({"simulate", "--preset", "paper-sim", "--estimator", "integral", "--target", "0.5",
                         "--duration", "5", "--out", csv_path, "--quiet"});
  ASSERT_EQ(o.exit_code, 0) << o.err;
  EXPECT_EQ(o.err, "") << "--quiet prints nothing on stderr";

  // stdout: exactly one line, a JSON object with the keys of SPEC §6
  const std::vector<std::string> out_lines = lines_of(o.out);
  ASSERT_EQ(out_lines.size(), 1u) << o.out;
  ASSERT_FALSE(o.out.empty());
  EXPECT_EQ(o.out.back(), '\n');
  Json metrics;
  ASSERT_NO_THROW(metrics = Json::parse(out_lines[0])) << out_lines[0];
  ASSERT_TRUE(metrics.is_object());
  for (const char* axis : {"x", "y", "z"}) {
    ASSERT_TRUE(metrics.contains(axis)) << axis;
    ASSERT_TRUE(metrics[axis].is_object()) << axis;
    for (const char* key : kAxisKeys) EXPECT_TRUE(metrics[axis].contains(key)) << axis << "." << key;
  }
  // paper-sim regulates x only: y and z do not apply
  for (const char* axis : {"y", "z"}) {
    for (const char* key : kAxisKeys) EXPECT_TRUE(metrics[axis][key].is_null()) << axis << "." << key;
  }
  for (const char* key : {"final_error_m", "rmse_m", "iae_m_s"}) {
    EXPECT_TRUE(metrics["x"][key].is_number()) << "x." << key;
  }
  EXPECT_EQ(metrics["samples"], 5000);
  EXPECT_EQ(metrics["dropped_samples"], 0);
  EXPECT_EQ(metrics["sim_time_s"], 5.0);
  ASSERT_TRUE(metrics["wall_time_s"].is_number());
  ASSERT_TRUE(metrics["realtime_factor"].is_number());
  const double wall_s = metrics["wall_time_s"].get<double>();
  EXPECT_GT(wall_s, 0.0);
  EXPECT_NEAR(metrics["realtime_factor"].get<double>(), 5.0 / wall_s, 1e-9 * 5.0 / wall_s);

  // CSV: the SPEC §6 header for one FMA plus the true tip, then one row per tick
  const std::vector<std::string> rows = lines_of(slurp(csv_path));
  ASSERT_FALSE(rows.empty());
  const std::vector<std::string> columns = expected_columns(1);
  EXPECT_EQ(split(rows[0], ','), columns);
  ASSERT_EQ(rows.size(), 5001u);
  double sum_sq = 0.0;
  double iae = 0.0;
  double last_error = 0.0;
  for (std::size_t i = 1; i < rows.size(); ++i) {
    const std::vector<std::string> f = split(rows[i], ',');
    ASSERT_EQ(f.size(), columns.size()) << "row " << i << ": " << rows[i];
    const long seq = std::stol(f[0]);
    ASSERT_EQ(seq, static_cast<long>(i - 1)) << "seq has a gap or is out of order";
    ASSERT_DOUBLE_EQ(std::stod(f[1]), static_cast<double>(seq) * 0.001) << "row " << i;
    ASSERT_EQ(f[2], "running");
    ASSERT_EQ(f[3], "integral");
    ASSERT_EQ(std::stod(f[7]), 0.5) << "target_x_m";
    // the metrics of the JSON line are those of these rows (x = column 4, x* = column 7)
    const double error = std::abs(std::stod(f[7]) - std::stod(f[4]));
    sum_sq += error * error;
    iae += error * 0.001;
    last_error = error;
  }
  EXPECT_NEAR(metrics["x"]["final_error_m"].get<double>(), last_error, 1e-12);
  EXPECT_NEAR(metrics["x"]["rmse_m"].get<double>(), std::sqrt(sum_sq / 5000.0), 1e-9);
  EXPECT_NEAR(metrics["x"]["iae_m_s"].get<double>(), iae, 1e-9);
}

TEST_F(SimulateCli, Fma2CsvHasTheSecondFmasColumns) {
  const std::string csv_path = path("fma2.csv");
  const Outcome o = run({"simulate", "--preset", "fma-2", "--duration", "0.05", "--out", csv_path, "--quiet"});
  ASSERT_EQ(o.exit_code, 0) << o.err;
  const std::vector<std::string> rows = lines_of(slurp(csv_path));
  ASSERT_EQ(rows.size(), 51u);
  EXPECT_EQ(split(rows[0], ','), expected_columns(2));
  for (std::size_t i = 1; i < rows.size(); ++i) {
    EXPECT_EQ(split(rows[i], ',').size(), expected_columns(2).size()) << "row " << i;
  }
  const Json metrics = Json::parse(lines_of(o.out).at(0));
  EXPECT_EQ(metrics["samples"], 50);
  // fma-2 regulates x, y and z
  for (const char* axis : {"x", "y", "z"}) EXPECT_TRUE(metrics[axis]["rmse_m"].is_number()) << axis;
}

// A bad command line: exit status 2 and one message that starts with "softarm:".
void expect_refused(const Outcome& o, const std::string& names) {
  EXPECT_EQ(o.exit_code, 2) << o.err;
  EXPECT_THAT(o.err, StartsWith("softarm:"));
  EXPECT_THAT(o.err, HasSubstr(names));
  EXPECT_EQ(o.out, "") << "nothing on stdout for a refused command";
}

TEST_F(SimulateCli, DbStoresTheRunAsACompletedTrialWithEverySample) {
  const fs::path db_path = dir_ / "trials.db";
  const Outcome o = run({"simulate", "--preset", "fma-1", "--estimator", "rbfnn", "--target", "0.01,0,0.004",
                         "--duration", "2", "--db", db_path.string()});
  ASSERT_EQ(o.exit_code, 0) << o.err;
  EXPECT_THAT(o.err, HasSubstr("stored as trial 1"));
  db::Database database(db_path);
  const std::vector<db::TrialRecord> trials = database.list_trials();
  ASSERT_EQ(trials.size(), 1u);
  EXPECT_EQ(trials[0].status, db::TrialStatus::kCompleted);
  EXPECT_EQ(trials[0].preset, "fma-1");
  EXPECT_EQ(trials[0].estimator, control::EstimatorKind::kRbfnn);
  EXPECT_EQ(database.sample_count(1), 2000);
  // the stored metrics are the line printed
  ASSERT_TRUE(trials[0].metrics_json);
  EXPECT_EQ(Json::parse(*trials[0].metrics_json)["x"], Json::parse(lines_of(o.out).back())["x"]);
  std::int64_t expect = 0;
  database.for_each_sample(1, [&](const control::Sample& sample) { EXPECT_EQ(sample.seq, expect++); });
  EXPECT_EQ(expect, 2000);
  // a second run adds a second trial to the same file
  ASSERT_EQ(run({"simulate", "--preset", "fma-1", "--duration", "1", "--db", db_path.string(), "--quiet"}).exit_code,
            0);
  EXPECT_EQ(database.list_trials().size(), 2u);
}

TEST_F(SimulateCli, DbLeavesAServersRunningTrialAlone) {
  // `serve` may be running a trial in the same file: simulate adds its own and recovers nothing.
  const fs::path db_path = dir_ / "shared.db";
  db::DatabaseOptions no_recovery;
  no_recovery.recover_running = false;
  std::int64_t running = 0;
  {
    db::Database server_side(db_path, no_recovery);
    db::TrialInfo info;
    info.name = "the server's";
    info.preset = "fma-1";
    info.fmas = 1;
    running = server_side.create_trial(info);
  }
  ASSERT_EQ(run({"simulate", "--preset", "fma-1", "--duration", "1", "--db", db_path.string(), "--quiet"}).exit_code,
            0);
  db::Database after(db_path, no_recovery);
  EXPECT_EQ(after.get_trial(running)->status, db::TrialStatus::kRunning);
  EXPECT_EQ(after.list_trials().size(), 2u);
}

TEST_F(SimulateCli, BadInputIsRefusedWithExitCode2) {
  expect_refused(run({"simulate", "--preset", "nope", "--quiet"}), "unknown preset 'nope'");
  expect_refused(run({"simulate", "--bogus", "--quiet"}), "unknown option '--bogus'");
  expect_refused(run({"simulate", "--target", "nan", "--quiet"}), "--target");
  expect_refused(run({"simulate", "--target", "nan", "--quiet"}), "finite");
  expect_refused(run({"simulate", "--gains", "kp=-1", "--quiet"}), "kp");
  expect_refused(run({"simulate", "--duration", "0", "--quiet"}), "--duration");
  expect_refused(run({"check-gains", "--preset", "nope"}), "unknown preset");
}

// --plan: every problem of the plan on stderr at once, exit 2; flags the plan sets are refused;
// --db keeps the plan in the config and each step as a plan_step event at its time.
TEST_F(SimulateCli, PlanProblemsAllOnStderrAndStepsLoggedWithDb) {
  {
    std::ofstream(path("bad.json")) << R"({"preset": "fma-1", "duration_s": 10, "colour": 1, "steps": [
      {"t_s": 0, "target_m": [0.5, 0.0, 0.5]}, {"t_s": 1, "gains": {"km": 1}}, {"t_s": 0.5, "estimator": "kalman"}]})";
  }
  const Outcome bad = run({"simulate", "--plan", path("bad.json"), "--quiet"});
  EXPECT_EQ(bad.exit_code, 2);
  EXPECT_TRUE(bad.out.empty());
  EXPECT_THAT(bad.err, HasSubstr("5 problem(s)"));
  EXPECT_THAT(bad.err, HasSubstr("colour: unknown field"));
  EXPECT_THAT(bad.err, HasSubstr("step 0: target_m: target (0.5, 0, 0.5) m is outside the reachable workspace"));
  EXPECT_THAT(bad.err, HasSubstr("step 1: gains: the merged gains fail the stability conditions (23a)"));
  EXPECT_THAT(bad.err, HasSubstr("step 2: estimator:"));
  EXPECT_THAT(bad.err, HasSubstr("step 2: t_s: times must increase"));
  expect_refused(run({"simulate", "--plan", path("bad.json"), "--target", "0.01", "--duration", "3", "--quiet"}),
                 "drop --target, --duration");
  expect_refused(run({"simulate", "--plan", path("bad.json"), "--path", "sine,x,0.001,4", "--quiet"}), "drop --path");

  {
    std::ofstream(path("good.json")) << R"({"preset": "fma-1", "duration_s": 2, "steps": [
      {"t_s": 0, "target_m": [0.009, 0.0, 0.004], "estimator": "integral"}, {"t_s": 1.5, "estimator": "rbfnn"}]})";
  }
  const Outcome good = run({"simulate", "--plan", path("good.json"), "--db", path("plan.db"), "--quiet"});
  ASSERT_EQ(good.exit_code, 0) << good.err;
  EXPECT_EQ(Json::parse(good.out)["samples"], 2000);
  db::Database database(path("plan.db"));
  const std::vector<db::TrialRecord> trials = database.list_trials();
  ASSERT_EQ(trials.size(), 1u);
  EXPECT_EQ(trials[0].name, "plan good integral");
  EXPECT_EQ(Json::parse(trials[0].config_json)["plan"]["steps"].size(), 2u);
  std::vector<double> times;
  for (const db::EventRecord& e : database.list_events(trials[0].id))
    if (e.kind == "plan_step") times.push_back(*e.t_s);
  ASSERT_EQ(times.size(), 2u);
  EXPECT_EQ(times[0], 0.0);
  EXPECT_NEAR(times[1], 1.5, 1e-12);
}

// --anti-windup on|off: paper-sim runs (12) as written by default (theta_hat winds past its
// 1.45 rad limit within 3 s), "on" clamps it; the trial config records the setting.
TEST_F(SimulateCli, AntiWindupFlagSwitchesTheClampAndIsRecorded) {
  const std::string db_path = path("aw.db");
  const auto max_theta_hat = [&](const std::vector<std::string>& extra) {
    std::vector<std::string> args = {"simulate", "--preset", "paper-sim",    "--target", "0.5",   "--duration",
                                     "3",        "--out",    path("aw.csv"), "--db",     db_path, "--quiet"};
    args.insert(args.end(), extra.begin(), extra.end());
    const Outcome o = run(args);
    EXPECT_EQ(o.exit_code, 0) << o.err;
    std::istringstream csv(slurp(path("aw.csv")));
    std::string line;
    std::getline(csv, line);
    const std::vector<std::string> header = split(line, ',');
    const auto column =
        static_cast<std::size_t>(std::find(header.begin(), header.end(), "theta_hat1_rad") - header.begin());
    double max = -1e9;
    while (std::getline(csv, line)) max = std::max(max, std::stod(split(line, ',').at(column)));
    return max;
  };
  EXPECT_GT(max_theta_hat({}), 2.0);
  EXPECT_GT(max_theta_hat({"--anti-windup", "off"}), 2.0);
  EXPECT_EQ(max_theta_hat({"--anti-windup", "on"}), 1.45);
  db::Database database(db_path);
  const std::vector<db::TrialRecord> trials = database.list_trials();
  ASSERT_EQ(trials.size(), 3u);
  EXPECT_EQ(Json::parse(trials[0].config_json)["anti_windup"], false) << "paper-sim's default";
  EXPECT_EQ(Json::parse(trials[1].config_json)["anti_windup"], false);
  EXPECT_EQ(Json::parse(trials[2].config_json)["anti_windup"], true);
  // fma-1 has it on unless told
  ASSERT_EQ(run({"simulate", "--preset", "fma-1", "--duration", "0.1", "--db", db_path, "--quiet"}).exit_code, 0);
  EXPECT_EQ(Json::parse(database.get_trial(4)->config_json)["anti_windup"], true);
  expect_refused(run({"simulate", "--anti-windup", "maybe", "--quiet"}), "--anti-windup must be on or off");
  EXPECT_THAT(run({"simulate", "--help"}).out, HasSubstr("--anti-windup on|off"));
}

// --shaping on|off: fma-1 has it off by default; the CSV's target columns stay the target that was
// asked for either way (the shaped reference is the controller's), while the tip leaves more
// gently with shaping on; the trial config records the setting.
TEST_F(SimulateCli, ShapingFlagSwitchesTheReferenceAndIsRecorded) {
  const std::string db_path = path("shaping.db");
  // The tip's x 0.3 s into a step from rest, and whether every target row is the target.
  const auto early_x = [&](const std::vector<std::string>& extra) {
    std::vector<std::string> args = {"simulate",          "--preset",   "fma-1", "--target",
                                     "0.009,0,0.004",     "--duration", "1",     "--out",
                                     path("shaping.csv"), "--db",       db_path, "--quiet"};
    args.insert(args.end(), extra.begin(), extra.end());
    const Outcome o = run(args);
    EXPECT_EQ(o.exit_code, 0) << o.err;
    std::istringstream csv(slurp(path("shaping.csv")));
    std::string line;
    std::getline(csv, line);
    const std::vector<std::string> header = split(line, ',');
    const auto column = [&](const char* name) {
      return static_cast<std::size_t>(std::find(header.begin(), header.end(), name) - header.begin());
    };
    double x = 0.0;
    while (std::getline(csv, line)) {
      const std::vector<std::string> row = split(line, ',');
      EXPECT_EQ(std::stod(row.at(column("target_x_m"))), 0.009);
      if (std::abs(std::stod(row.at(column("t_s"))) - 0.3) < 1e-9) x = std::stod(row.at(column("true_tip_x_m")));
    }
    return x;
  };
  const double unshaped = early_x({});
  EXPECT_EQ(early_x({"--shaping", "off"}), unshaped) << "off is fma-1's default";
  const double shaped = early_x({"--shaping", "on"});
  EXPECT_LT(shaped, unshaped - 1e-3) << "shaped, the reference is still on its way at 0.3 s";
  db::Database database(db_path);
  const std::vector<db::TrialRecord> trials = database.list_trials();
  ASSERT_EQ(trials.size(), 3u);
  EXPECT_EQ(Json::parse(trials[0].config_json)["shaping"], false) << "fma-1's default";
  EXPECT_EQ(Json::parse(trials[2].config_json)["shaping"], true);
  ASSERT_EQ(run({"simulate", "--preset", "fma-2", "--duration", "0.1", "--db", db_path, "--quiet"}).exit_code, 0);
  EXPECT_EQ(Json::parse(database.get_trial(4)->config_json)["shaping"], true) << "fma-2's default";
  expect_refused(run({"simulate", "--shaping", "maybe", "--quiet"}), "--shaping must be on or off");
  EXPECT_THAT(run({"simulate", "--help"}).out, HasSubstr("--shaping on|off"));
}

// `softarm figure`: three trials stored by simulate --db, named, drawn overlaid into one PNG of
// the size asked for, each trial in its own colour (the plot's palette: blue, red, green).
TEST_F(SimulateCli, FigureOverlaysThreeStoredTrials) {
  const std::string db_path = path("figs.db");
  const std::vector<std::string> targets = {"0.3", "0.4", "0.5"};
  for (std::size_t i = 0; i < targets.size(); ++i) {
    const Outcome o = run({"simulate", "--preset", "paper-sim", "--target", targets[i], "--duration", "2", "--db",
                           db_path, "--name", "x* = " + targets[i]});
    ASSERT_EQ(o.exit_code, 0) << o.err;
    EXPECT_THAT(o.err, HasSubstr("stored as trial " + std::to_string(i + 1)));
  }
  {
    db::Database database(db_path);
    EXPECT_EQ(database.get_trial(2)->name, "x* = 0.4");
  }
  const std::string png_path = path("three.png");
  const Outcome o = run({"figure", "--db", db_path, "--trials", "1,2,3", "--out", png_path, "--title", "three",
                         "--width", "900", "--height", "600"});
  ASSERT_EQ(o.exit_code, 0) << o.err;
  EXPECT_TRUE(o.out.empty()) << o.out;
  const std::string bytes = slurp(png_path);
  const cv::Mat img = cv::imdecode(std::vector<std::uint8_t>(bytes.begin(), bytes.end()), cv::IMREAD_COLOR);
  ASSERT_FALSE(img.empty()) << "not a PNG";
  EXPECT_EQ(img.cols, 900);
  EXPECT_EQ(img.rows, 600);
  for (const cv::Vec3b& bgr : {cv::Vec3b(180, 119, 31), cv::Vec3b(40, 39, 214), cv::Vec3b(44, 160, 44)}) {
    int pixels = 0;
    for (int r = 0; r < img.rows; ++r)
      for (int c = 0; c < img.cols; ++c) pixels += img.at<cv::Vec3b>(r, c) == bgr ? 1 : 0;
    EXPECT_GT(pixels, 200) << "trial colour " << bgr << " missing";
  }
  // One trial alone is the single-trial figure, as plot.png without ?compare=.
  ASSERT_EQ(run({"figure", "--db", db_path, "--trials", "2", "--out", path("one.png")}).exit_code, 0);
  const std::string one = slurp(path("one.png"));
  const cv::Mat one_img = cv::imdecode(std::vector<std::uint8_t>(one.begin(), one.end()), cv::IMREAD_COLOR);
  EXPECT_EQ(one_img.cols, 1200);
  EXPECT_EQ(one_img.rows, 800);
}

TEST_F(SimulateCli, FigureBadInputIsRefusedWithExitCode2) {
  const std::string db_path = path("figs.db");
  ASSERT_EQ(run({"simulate", "--duration", "1", "--db", db_path, "--quiet"}).exit_code, 0);
  const std::string png = path("f.png");
  expect_refused(run({"figure", "--trials", "1", "--out", png}), "--db");
  expect_refused(run({"figure", "--db", db_path, "--out", png}), "--trials");
  expect_refused(run({"figure", "--db", db_path, "--trials", "1"}), "--out");
  expect_refused(run({"figure", "--db", path("missing.db"), "--trials", "1", "--out", png}), "no database file");
  EXPECT_FALSE(fs::exists(path("missing.db"))) << "a missing database must not be created";
  expect_refused(run({"figure", "--db", db_path, "--trials", "1,7", "--out", png}), "no trial 7");
  expect_refused(run({"figure", "--db", db_path, "--trials", "1,x", "--out", png}), "--trials");
  expect_refused(run({"figure", "--db", db_path, "--trials", "1,1", "--out", png}), "given twice");
  expect_refused(run({"figure", "--db", db_path, "--trials", "0", "--out", png}), "--trials");
  expect_refused(run({"figure", "--db", db_path, "--trials", "1,2,3,4,5,6,7", "--out", png}), "at most 6");
  expect_refused(run({"figure", "--db", db_path, "--trials", "1", "--out", png, "--width", "100"}), "--width");
  expect_refused(run({"figure", "--db", db_path, "--trials", "1", "--out", png, "--signals", "tip,nope"}), "--signals");
  expect_refused(run({"figure", "--db", db_path, "--trials", "1", "--out", png, "--bogus"}), "unknown option");
  {
    std::ofstream junk(path("junk.db"));
    junk << "not a database, not at all, just text long enough to be read as a header\n";
  }
  expect_refused(run({"figure", "--db", path("junk.db"), "--trials", "1", "--out", png}), "cannot read");
  expect_refused(run({"figure", "--db", db_path, "--trials", "1", "--out", path("no-dir/f.png")}), "cannot write");
  EXPECT_FALSE(fs::exists(png)) << "a refused figure writes nothing";
  const Outcome help = run({"figure", "--help"});
  EXPECT_EQ(help.exit_code, 0);
  EXPECT_THAT(help.out, HasSubstr("--trials ID[,ID...]"));
  EXPECT_THAT(run({"help"}).out, HasSubstr("figure"));
}

TEST_F(SimulateCli, UnreachableTargetNamesTheNearestReachablePoint) {
  // A 1 m arm cannot put its tip at x = 5 m.
  const std::string csv_path = path("never.csv");
  const Outcome o = run({"simulate", "--preset", "paper-sim", "--target", "5", "--out", csv_path, "--quiet"});
  expect_refused(o, "nearest reachable point");
  EXPECT_THAT(o.err, HasSubstr("outside the reachable workspace"));
  EXPECT_FALSE(fs::exists(csv_path)) << "a refused run writes no CSV";
}

TEST_F(SimulateCli, PathRunsWithItsTrackingMetricsAndMovingTargetColumns) {
  // Waypoints from a CSV file, minimum-jerk, on fma-1: the CSV's target columns follow them.
  const std::string way = path("way.csv");
  {
    std::ofstream f(way);
    f << "t_s,x_m,y_m,z_m\n0,0.005,0,0.003\n0.5,0.007,0,0.003\n1.0,0.007,0,0.001\n";
  }
  const std::string csv_path = path("way-run.csv");
  const Outcome o = run({"simulate", "--preset", "fma-1", "--path", "waypoints," + way + ",min-jerk", "--duration",
                         "1.5", "--out", csv_path, "--quiet"});
  ASSERT_EQ(o.exit_code, 0) << o.err;
  const std::vector<std::string> rows = lines_of(slurp(csv_path));
  ASSERT_EQ(rows.size(), 1501u);
  const auto target_x = [&](std::size_t row) { return std::stod(split(rows[row], ',')[7]); };
  EXPECT_DOUBLE_EQ(target_x(1), 0.005);
  EXPECT_NEAR(target_x(251), 0.006, 1e-12);  // t = 0.25 s: half-way in time is half-way in space
  EXPECT_DOUBLE_EQ(target_x(1500), 0.007);
  const Json metrics = Json::parse(lines_of(o.out).at(0));
  ASSERT_TRUE(metrics["tracking"].is_object()) << o.out;
  for (const char* key : {"rms_m", "max_m", "lag_s"}) EXPECT_TRUE(metrics["tracking"]["x"].contains(key));
  EXPECT_TRUE(metrics["tracking"]["y"]["rms_m"].is_null());
  // A sine centred on --target.
  const Outcome sine = run({"simulate", "--preset", "fma-1", "--target", "0.006,0,0.002", "--path", "sine,z,0.001,0.5",
                            "--duration", "1", "--quiet"});
  ASSERT_EQ(sine.exit_code, 0) << sine.err;
  EXPECT_TRUE(Json::parse(lines_of(sine.out).at(0))["tracking"]["z"]["lag_s"].is_number()) << sine.out;
}

TEST_F(SimulateCli, BadPathsAreRefusedWithExitCode2) {
  expect_refused(run({"simulate", "--path", "spiral,x,1,1", "--quiet"}), "--path must be sine");
  expect_refused(run({"simulate", "--path", "sine,w,0.1,1", "--quiet"}), "AXIS must be x, y or z");
  expect_refused(run({"simulate", "--path", "sine,x,-0.1,1", "--quiet"}), "AMPLITUDE_M must be >= 0");
  expect_refused(run({"simulate", "--path", "circle,xz,0.1,0", "--quiet"}), "PERIOD_S must be > 0");
  expect_refused(run({"simulate", "--path", "circle,zx,0.1,1", "--quiet"}), "PLANE must be xy, xz or yz");
  expect_refused(run({"simulate", "--path", "circle,xz,0.1", "--quiet"}), "takes 3 values");
  expect_refused(run({"simulate", "--path", "waypoints," + path("missing.csv"), "--quiet"}), "cannot read");
  const std::string bad = path("bad.csv");
  {
    std::ofstream f(bad);
    f << "t_s,x_m,y_m,z_m\n0,0.005,0,0.003\n0,0.006,0,0.003\n";
  }
  expect_refused(run({"simulate", "--preset", "fma-1", "--path", "waypoints," + bad, "--quiet"}), "line 3");
  // Unreachable: the first unreachable point and the nearest reachable one.
  const Outcome far =
      run({"simulate", "--preset", "paper-sim", "--target", "0.5", "--path", "sine,x,0.8,10", "--quiet"});
  expect_refused(far, "leaves the reachable workspace");
  EXPECT_THAT(far.err, HasSubstr("nearest reachable point"));
  // A coordinate the preset does not regulate.
  expect_refused(run({"simulate", "--preset", "fma-1", "--path", "sine,y,0.001,1", "--quiet"}), "does not regulate");
  // The help names every field.
  const Outcome help = run({"simulate", "--help"});
  for (const char* field : {"sine,AXIS,AMPLITUDE_M,PERIOD_S", "circle,PLANE,RADIUS_M,PERIOD_S", "waypoints,FILE.csv",
                            "t_s,x_m,y_m,z_m", "min-jerk"})
    EXPECT_THAT(help.out, HasSubstr(field));
}

TEST_F(SimulateCli, TargetJustOutsideTheWorkspaceIsRegulatedWithANote) {
  // paper-sim reaches |x| <= s(1.45) = (1/3)(sin(1.45/3) + sin(2 1.45/3) + sin(1.45)); 50 um
  // beyond it is within the 0.1 mm tolerance.
  const double s_max = (std::sin(1.45 / 3) + std::sin(2 * 1.45 / 3) + std::sin(1.45)) / 3;
  const std::string beyond = std::to_string(s_max + 5e-5);
  const std::string csv_path = path("edge.csv");
  const Outcome o =
      run({"simulate", "--preset", "paper-sim", "--target", beyond, "--duration", "0.01", "--out", csv_path});
  ASSERT_EQ(o.exit_code, 0) << o.err;
  EXPECT_THAT(o.err, HasSubstr("note: target"));
  EXPECT_THAT(o.err, HasSubstr("nearest reachable point"));
  const std::vector<std::string> rows = lines_of(slurp(csv_path));
  EXPECT_NEAR(std::stod(split(rows.at(1), ',')[7]), s_max, 1e-6);
  expect_refused(run({"simulate", "--preset", "paper-sim", "--target", std::to_string(s_max + 2e-4), "--quiet"}),
                 "outside the reachable workspace");
}

TEST_F(SimulateCli, CheckGainsReportsPassAndFail) {
  {
    const Outcome o = run({"check-gains", "--preset", "fma-1"});
    ASSERT_EQ(o.exit_code, 0) << o.err;
    const std::vector<std::string> lines = lines_of(o.out);
    ASSERT_EQ(lines.size(), 1u) << o.out;
    const Json report = Json::parse(lines[0]);
    EXPECT_EQ(report["ok"], true);
    EXPECT_EQ(report["preset"], "fma-1");
  }
  {
    // km R = 1 * 0.1 = 0.1 <= 1/3: (23a) alpha^2 - 4 alpha + 1 + 1/(km R) < 0 has no solution
    const Outcome o = run({"check-gains", "--preset", "paper-sim", "--gains", "km=1,kv=10"});
    EXPECT_EQ(o.exit_code, 1) << o.err;
    const Json report = Json::parse(lines_of(o.out).at(0));
    EXPECT_EQ(report["ok"], false);
    EXPECT_EQ(report["alpha_interval_exists"], false);
    EXPECT_EQ(report["gains"]["km"], 1.0);
    bool found = false;
    for (const Json& q : report["inequalities"]) {
      if (q["id"] == "23a") {
        found = true;
        EXPECT_EQ(q["holds"], false);
      }
    }
    EXPECT_TRUE(found) << "no inequality 23a in the report";
  }
}

TEST_F(SimulateCli, LongRunShowsProgressOnStderrOnly) {
  // Progress is throttled to one update per 0.5 s of wall time: on a fast machine the paper's
  // 150 s run (~0.3 s) ends before the first one, so the run is made long enough to show some.
  const Outcome o = run({"simulate", "--preset", "paper-sim", "--target", "0.5", "--duration", "1500"});
  ASSERT_EQ(o.exit_code, 0) << o.err;
  ASSERT_EQ(lines_of(o.out).size(), 1u) << "progress must not reach stdout: " << o.out;
  const Json metrics = Json::parse(lines_of(o.out)[0]);
  EXPECT_EQ(metrics["samples"], 1500000);
  const double wall_s = metrics["wall_time_s"].get<double>();
  if (wall_s < 0.75) {
    GTEST_SKIP() << "the run took only " << wall_s << " s, too fast for a progress update";
  }
  EXPECT_THAT(o.err, HasSubstr("simulate: "));
  EXPECT_THAT(o.err, HasSubstr(" %"));
  EXPECT_THAT(o.err, HasSubstr("simulate: 100 %"));
}

TEST_F(SimulateCli, PaperDurationRunWithoutQuietKeepsStdoutClean) {
  // The brief's 150 s paper-sim run: whatever progress appears goes to stderr.
  const Outcome o = run({"simulate", "--preset", "paper-sim", "--target", "0.5", "--duration", "150"});
  ASSERT_EQ(o.exit_code, 0) << o.err;
  ASSERT_EQ(lines_of(o.out).size(), 1u) << o.out;
  EXPECT_EQ(Json::parse(lines_of(o.out)[0])["samples"], 150000);
  const double wall_s = Json::parse(lines_of(o.out)[0])["wall_time_s"].get<double>();
  if (!o.err.empty()) {
    EXPECT_THAT(o.err, StartsWith("\rsimulate: "));
  }
  std::cout << "[          ] 150 s of paper-sim took " << wall_s << " s wall; stderr "
            << (o.err.empty() ? "empty" : "has progress") << '\n';
}

// simulate --mcap: the run as MCAP, every sample on /softarm/state (trial_id null, the CSV's
// values), read back through its chunks; the same run's --db trial exported by `softarm export`
// carries the same samples with the trial's id.
TEST_F(SimulateCli, McapHasEverySampleAndExportWritesTheStoredTrial) {
  const std::string csv = path("run.csv"), mcap = path("run.mcap"), db_path = path("run.db");
  const Outcome o = run(
      {"simulate", "--preset", "fma-2", "--duration", "2", "--out", csv, "--mcap", mcap, "--db", db_path, "--quiet"});
  ASSERT_EQ(o.exit_code, 0) << o.err;
  const std::vector<std::string> rows = lines_of(slurp(csv));
  ASSERT_EQ(rows.size(), 2001u);

  const auto states = [](const std::string& file) {
    const std::string bytes = slurp(file);
    const testing::mcap::Contents contents = testing::mcap::read_all(bytes);
    std::vector<Json> out;
    for (const testing::mcap::Message& m : contents.messages)
      if (contents.topics.at(m.channel_id) == "/softarm/state") out.push_back(Json::parse(m.data));
    return out;
  };
  const std::vector<Json> simulated = states(mcap);
  ASSERT_EQ(simulated.size(), 2000u);
  for (std::size_t i = 0; i < simulated.size(); ++i) {
    const std::vector<std::string> cells = split(rows[i + 1], ',');
    ASSERT_EQ(simulated[i]["seq"], std::stoll(cells[0]));
    EXPECT_TRUE(simulated[i]["trial_id"].is_null());
    EXPECT_EQ(simulated[i]["tip_m"][0].get<double>(), std::stod(cells[4])) << i;
    EXPECT_EQ(simulated[i]["segments"][1]["pressure_kpa"][2].get<double>(), std::stod(cells[27])) << i;
  }

  const std::string exported = path("trial.mcap");
  const Outcome e = run({"export", "--db", db_path, "--trial", "1", "--mcap", exported, "--csv", path("trial.csv"),
                         "--json", path("trial.json"), "--quiet"});
  ASSERT_EQ(e.exit_code, 0) << e.err;
  EXPECT_EQ(slurp(path("trial.csv")), slurp(csv)) << "the stored trial's CSV is the run's";
  EXPECT_EQ(Json::parse(slurp(path("trial.json")))["samples"].size(), 2000u);
  const std::vector<Json> stored = states(exported);
  ASSERT_EQ(stored.size(), simulated.size());
  for (std::size_t i = 0; i < stored.size(); ++i) {
    EXPECT_EQ(stored[i]["trial_id"], 1);
    Json a = stored[i], b = simulated[i];
    a.erase("trial_id");
    b.erase("trial_id");
    ASSERT_EQ(a, b) << i;
  }
}

TEST_F(SimulateCli, ExportBadInputIsRefusedWithExitCode2) {
  const std::string db_path = path("e.db");
  ASSERT_EQ(run({"simulate", "--duration", "1", "--db", db_path, "--quiet"}).exit_code, 0);
  const std::string out = path("e.mcap");
  expect_refused(run({"export", "--trial", "1", "--mcap", out}), "--db");
  expect_refused(run({"export", "--db", db_path, "--mcap", out}), "--trial");
  expect_refused(run({"export", "--db", db_path, "--trial", "1"}), "--mcap");
  expect_refused(run({"export", "--db", path("missing.db"), "--trial", "1", "--mcap", out}), "no database file");
  expect_refused(run({"export", "--db", db_path, "--trial", "2", "--mcap", out}), "no trial 2");
  expect_refused(run({"export", "--db", db_path, "--trial", "x", "--mcap", out}), "--trial");
  expect_refused(run({"export", "--db", db_path, "--trial", "1", "--mcap", path("no/such/dir/e.mcap")}),
                 "cannot write");
  EXPECT_FALSE(fs::exists(out));
  const Outcome help = run({"export", "--help"});
  EXPECT_EQ(help.exit_code, 0);
  EXPECT_THAT(help.out, HasSubstr("usage: softarm export"));
}

}  // namespace
}  // namespace softarm
