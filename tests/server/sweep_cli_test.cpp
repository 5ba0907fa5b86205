// `softarm sweep` and `softarm sweep-merge` end to end: the real binary, as a user runs it, in a
// temporary directory. The CSV's columns and values, the summary line, heatmaps and
// summary.json, usage errors, shards merged back into the full run's file byte for byte, and the
// Slurm script run through a stand-in sbatch.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <charconv>
#include <cstdlib>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "control/presets.hpp"
#include "tests/closed_loop/model_tip.hpp"
#include "tests/server/serve_support.hpp"
#include "tests/temp_dir.hpp"

#ifndef SOFTARM_BIN
#error "SOFTARM_BIN (path of the softarm executable) must be defined by the build"
#endif

namespace softarm {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;
using Json = nlohmann::json;

struct Outcome {
  int exit_code = -1;
  std::string log;  // stdout and stderr
  Json summary;     // the JSON line on stdout (null if none)
};

std::string slurp(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

std::vector<std::string> lines_of(const std::string& text) {
  std::vector<std::string> out;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) out.push_back(line);
  return out;
}

std::vector<std::string> fields_of(const std::string& line) {
  std::vector<std::string> out;
  std::string field;
  bool quoted = false;
  for (std::size_t i = 0; i < line.size(); ++i) {
    const char c = line[i];
    if (quoted) {
      if (c == '"' && i + 1 < line.size() && line[i + 1] == '"')
        field += line[++i];
      else if (c == '"')
        quoted = false;
      else
        field += c;
    } else if (c == '"') {
      quoted = true;
    } else if (c == ',') {
      out.push_back(field);
      field.clear();
    } else {
      field += c;
    }
  }
  out.push_back(field);
  return out;
}

double number(const std::string& text) {
  double v = 0.0;
  const auto r = std::from_chars(text.data(), text.data() + text.size(), v);
  EXPECT_TRUE(r.ec == std::errc{} && r.ptr == text.data() + text.size()) << "'" << text << "'";
  return v;
}

class SweepCli : public ::testing::Test {
 protected:
  Outcome run(std::vector<std::string> args) {
    args.insert(args.begin(), SOFTARM_BIN);
    testing::ChildProcess child(args, dir_.file("log.txt"));
    Outcome o;
    const int status = child.wait();
    if (WIFEXITED(status)) o.exit_code = WEXITSTATUS(status);
    o.log = child.log_text();
    for (const std::string& line : lines_of(o.log))
      if (!line.empty() && line[0] == '{') o.summary = Json::parse(line, nullptr, false);
    return o;
  }
  std::string path(const char* name) const { return dir_.file(name).string(); }

  // fma-1, theta {0.3, 0.9} x phi {-0.4, 0.4}, two estimators: 8 runs.
  std::vector<std::string> small_grid(double duration_s) const {
    std::ostringstream d;
    d << duration_s;
    return {"sweep",
            "--preset",
            "fma-1",
            "--estimators",
            "integral,rbfnn:paper",
            "--grid",
            "theta=0.3,0.9,phi=-0.4:0.4:2",
            "--duration",
            d.str()};
  }

  testing::TempDir dir_{"softarm-sweep"};
};

TEST_F(SweepCli, SmallGridRowsColumnsSummaryAndPlots) {
  std::vector<std::string> args = small_grid(3.0);
  for (const char* a : {"--jobs", "2", "--out", "", "--plot", ""}) args.emplace_back(a);
  args[args.size() - 3] = path("grid.csv");
  args[args.size() - 1] = path("plots");
  const Outcome o = run(args);
  ASSERT_EQ(o.exit_code, 0) << o.log;

  const std::vector<std::string> lines = lines_of(slurp(path("grid.csv")));
  ASSERT_EQ(lines.size(), 9u);
  EXPECT_EQ(lines[0],
            "index,target_index,x_m,y_m,z_m,theta1_rad,phi1_rad,estimator,gains_index,kp,km,kv,alpha,ki,reached_1mm,"
            "settle_1mm_s,overshoot_pct,step_m,final_error_m,iae_m_s,effort_u2_s,failure,failure_detail");
  const control::Preset preset = *control::find_preset("fma-1");
  const double thetas[] = {0.3, 0.9};
  const double phis[] = {-0.4, 0.4};
  for (std::size_t i = 0; i < 8; ++i) {
    const std::vector<std::string> f = fields_of(lines[i + 1]);
    ASSERT_EQ(f.size(), 23u) << lines[i + 1];
    EXPECT_EQ(f[0], std::to_string(i));
    EXPECT_EQ(f[1], std::to_string(i / 2));
    const double theta = thetas[i / 4];
    const double phi = phis[(i / 2) % 2];
    EXPECT_EQ(number(f[5]), theta);
    EXPECT_EQ(number(f[6]), phi);
    // The target is the model's tip there, printed so that it reads back as the same double.
    const control::Vec3 tip = testing::model_tip(preset, theta, phi);
    EXPECT_EQ(number(f[2]), tip.x()) << f[2];
    EXPECT_EQ(number(f[3]), tip.y()) << f[3];
    EXPECT_EQ(number(f[4]), tip.z()) << f[4];
    EXPECT_EQ(f[7], i % 2 == 0 ? "integral" : "rbfnn:paper");
    EXPECT_EQ(f[8], "0");
    EXPECT_EQ(number(f[9]), preset.gains.kp);
    EXPECT_EQ(number(f[13]), preset.gains.ki);
    if (i % 2 == 0) {
      // The integral observer reaches these within 1 mm in well under 3 s (README workspace map).
      EXPECT_EQ(f[14], "1") << lines[i + 1];
      EXPECT_GT(number(f[15]), 0.0);
      EXPECT_LT(number(f[15]), 2.5);
      EXPECT_LT(number(f[18]), 1e-3);
      EXPECT_EQ(f[21], "");
    }
    if (f[14] == "0") {
      EXPECT_EQ(f[15], "") << "no settle time for a miss";
      EXPECT_EQ(f[21], "never_within_1mm");
    }
    EXPECT_GT(number(f[19]), 0.0);  // iae
    EXPECT_GT(number(f[20]), 0.0);  // effort
  }

  ASSERT_TRUE(o.summary.is_object()) << o.log;
  EXPECT_EQ(o.summary["runs"], 8);
  EXPECT_EQ(o.summary["runs_total"], 8);
  EXPECT_EQ(o.summary["jobs"], 2);
  ASSERT_EQ(o.summary["estimators"].size(), 2u);
  EXPECT_EQ(o.summary["estimators"][0]["estimator"], "integral");
  EXPECT_EQ(o.summary["estimators"][0]["runs"], 4);
  EXPECT_EQ(o.summary["estimators"][0]["reached"], 4);
  EXPECT_TRUE(o.summary["estimators"][0]["settle_1mm_s"]["median"].is_number());
  // Progress on stderr, lines (not a terminal): runs done / total, rate and ETA.
  EXPECT_THAT(o.log, HasSubstr("8/8 runs"));
  EXPECT_THAT(o.log, HasSubstr("runs/s"));
  EXPECT_THAT(o.log, HasSubstr("ETA"));

  for (const char* png : {"settle_integral.png", "settle_rbfnn_paper.png"}) {
    const cv::Mat image = cv::imread((dir_.path() / "plots" / png).string(), cv::IMREAD_COLOR);
    ASSERT_FALSE(image.empty()) << png;
    EXPECT_EQ(image.cols, 1000);
    EXPECT_EQ(image.rows, 700);
  }
  const Json summary = Json::parse(slurp(dir_.path() / "plots" / "summary.json"));
  EXPECT_EQ(summary["estimators"], o.summary["estimators"]);
  EXPECT_EQ(summary["estimators"][1]["estimator"], "rbfnn:paper");
  EXPECT_TRUE(summary["estimators"][1]["failures"].contains("never_within_1mm"));
}

TEST_F(SweepCli, ShardsMergeIntoTheFullRunByteForByte) {
  std::vector<std::string> full = small_grid(2.0);
  for (const std::string& a : {std::string("--out"), path("full.csv"), std::string("--quiet")}) full.push_back(a);
  ASSERT_EQ(run(full).exit_code, 0);
  for (int i = 0; i < 2; ++i) {
    std::vector<std::string> shard = small_grid(2.0);
    const std::string out = path(i == 0 ? "s0.csv" : "s1.csv");
    for (const std::string& a : {std::string("--shard"), std::to_string(i) + "/2", std::string("--jobs"),
                                 std::string("1"), std::string("--out"), out, std::string("--quiet")})
      shard.push_back(a);
    const Outcome o = run(shard);
    ASSERT_EQ(o.exit_code, 0) << o.log;
    EXPECT_EQ(o.summary["runs"], 4);
    EXPECT_EQ(o.summary["shard"], std::to_string(i) + "/2");
    const std::vector<std::string> lines = lines_of(slurp(out));
    ASSERT_EQ(lines.size(), 5u);
    for (std::size_t k = 1; k < lines.size(); ++k) EXPECT_EQ(std::stoi(lines[k]) % 2, i) << lines[k];
  }
  const Outcome merged = run({"sweep-merge", path("merged.csv"), path("s1.csv"), path("s0.csv"), "--runs", "8"});
  ASSERT_EQ(merged.exit_code, 0) << merged.log;
  EXPECT_EQ(slurp(path("merged.csv")), slurp(path("full.csv")));

  // What does not fit is refused, named.
  Outcome o = run({"sweep-merge", path("bad.csv"), path("s0.csv")});
  EXPECT_EQ(o.exit_code, 2);
  EXPECT_THAT(o.log, HasSubstr("runs missing (index 1, 3, 5"));
  o = run({"sweep-merge", path("bad.csv"), path("s0.csv"), path("s1.csv"), path("s0.csv")});
  EXPECT_EQ(o.exit_code, 2);
  EXPECT_THAT(o.log, HasSubstr("run 0 is in"));
  o = run({"sweep-merge", path("bad.csv"), path("s0.csv"), path("s1.csv"), "--runs", "9"});
  EXPECT_EQ(o.exit_code, 2);
  EXPECT_THAT(o.log, HasSubstr("1 of 9 runs missing (index 8)"));
  {
    std::ofstream other(path("other.csv"));
    other << "index,target_index,x_m\n1,0,0.01\n";
  }
  o = run({"sweep-merge", path("bad.csv"), path("s0.csv"), path("other.csv")});
  EXPECT_EQ(o.exit_code, 2);
  EXPECT_THAT(o.log, HasSubstr("header of"));
  EXPECT_FALSE(fs::exists(path("bad.csv")));
}

TEST_F(SweepCli, TargetsFileAnyColumnOrderAndUnreachableRows) {
  {
    std::ofstream csv(path("targets.csv"));
    const control::Vec3 t = testing::model_tip(*control::find_preset("fma-1"), 0.6, 0.4);
    csv.precision(17);
    csv << "name,z_m,x_m,y_m\n"
        << "a," << t.z() << "," << t.x() << "," << t.y() << "\n\n"
        << "far,0.5,0.5,0.5\n";
  }
  const Outcome o = run({"sweep", "--preset", "fma-1", "--estimators", "integral", "--targets", path("targets.csv"),
                         "--duration", "2", "--out", path("t.csv"), "--plot", path("tplots"), "--quiet"});
  ASSERT_EQ(o.exit_code, 0) << o.log;
  const std::vector<std::string> lines = lines_of(slurp(path("t.csv")));
  ASSERT_EQ(lines.size(), 3u);
  EXPECT_EQ(lines[0].find("theta"), std::string::npos) << "no grid columns without --grid";
  const std::vector<std::string> far = fields_of(lines[2]);
  ASSERT_EQ(far.size(), 21u) << lines[2];
  EXPECT_EQ(far[1], "1");
  EXPECT_EQ(number(far[2]), 0.5);
  EXPECT_EQ(far[12], "0");
  EXPECT_EQ(far[19], "unreachable");
  EXPECT_THAT(far[20], HasSubstr("outside the reachable workspace"));
  EXPECT_EQ(o.summary["estimators"][0]["failures"]["unreachable"], 1);
  const cv::Mat image = cv::imread((dir_.path() / "tplots" / "settle_integral.png").string(), cv::IMREAD_COLOR);
  EXPECT_FALSE(image.empty());
}

TEST_F(SweepCli, UsageErrorsExit2WithAMessage) {
  {
    std::ofstream bad(path("bad.csv"));
    bad << "x_m,y_m,z_m\n0.01,0.02,0.0\n0.01,oops,0.0\n";
    std::ofstream noz(path("noz.csv"));
    noz << "x_m,y_m\n0.01,0.02\n";
  }
  const std::string grid = "theta=0.3,phi=0";
  const std::vector<std::pair<std::vector<std::string>, std::string>> cases = {
      {{"sweep", "--estimators", "integral", "--grid", grid}, "needs --preset"},
      {{"sweep", "--preset", "fma-1", "--grid", grid}, "needs --estimators"},
      {{"sweep", "--preset", "fma-1", "--estimators", "integral"}, "--targets FILE.csv or --grid"},
      {{"sweep", "--preset", "fma-1", "--estimators", "kalman", "--grid", grid}, "--estimators: 'kalman'"},
      {{"sweep", "--preset", "fma-1", "--estimators", "rbfnn:fancy", "--grid", grid}, "'rbfnn:fancy'"},
      {{"sweep", "--preset", "fma-1", "--estimators", "integral,integral", "--grid", grid}, "given twice"},
      {{"sweep", "--preset", "fma-1", "--estimators", "integral", "--grid", "theta=0.3"}, "phi1 too"},
      {{"sweep", "--preset", "fma-1", "--estimators", "integral", "--grid", "theta=0.3,phi=0,theta2=0.1"},
       "does not regulate theta2"},
      {{"sweep", "--preset", "fma-2", "--estimators", "integral", "--grid", "theta1=0.3,theta2=0.2"}, "phi1 too"},
      {{"sweep", "--preset", "fma-1", "--estimators", "integral", "--grid", "theta=0.3:1.2"}, "A:B:N"},
      {{"sweep", "--preset", "fma-1", "--estimators", "integral", "--grid", grid, "--shard", "2/2"}, "0-based"},
      {{"sweep", "--preset", "fma-1", "--estimators", "integral", "--grid", grid, "--gains", "kp=0.2;kq=1"},
       "unknown gain 'kq'"},
      {{"sweep", "--preset", "fma-1", "--estimators", "integral", "--grid", grid, "--force", "1,2"}, "T0,FX,FY,FZ"},
      {{"sweep", "--preset", "fma-1", "--estimators", "integral", "--targets", path("bad.csv")}, "bad.csv line 3"},
      {{"sweep", "--preset", "fma-1", "--estimators", "integral", "--targets", path("noz.csv")}, "no column z_m"},
      {{"sweep", "--preset", "fma-1", "--estimators", "integral", "--targets", path("bad.csv"), "--grid", grid},
       "not both"},
      {{"sweep", "--preset", "fma-1", "--estimators", "integral", "--grid", grid, "--emit-slurm", path("x.sh")},
       "--shards N"},
      {{"sweep", "--preset", "fma-1", "--estimators", "integral", "--grid", grid, "--shaping", "maybe"},
       "--shaping must be on or off"},
      {{"sweep", "--preset", "fma-1", "--estimators", "integral", "--grid", grid, "--anti-windup", "1"},
       "--anti-windup must be on or off"},
      {{"sweep-merge", path("out.csv")}, "at least one shard CSV"},
  };
  for (const auto& [args, message] : cases) {
    const Outcome o = run(args);
    EXPECT_EQ(o.exit_code, 2) << args.back() << "\n" << o.log;
    EXPECT_THAT(o.log, HasSubstr(message)) << args.back();
  }
  Outcome help = run({"--help"});
  EXPECT_THAT(help.log, HasSubstr("sweep "));
  EXPECT_THAT(help.log, HasSubstr("sweep-merge"));
  help = run({"sweep", "--help"});
  EXPECT_EQ(help.exit_code, 0);
  EXPECT_THAT(help.log, HasSubstr("--grid SPEC"));
}

// --shaping and --anti-windup set the preset's switches for every run, and the summary says which
// ran: fma-2's whip (a step from its held rest pose) is what shaping removes (README, "Reference
// shaping"); here a fresh start, where the two differ less but still differ.
TEST_F(SweepCli, ShapingAndAntiWindupSwitchesReachEveryRun) {
  const std::vector<std::string> base = {
      "sweep",      "--preset", "fma-2",  "--estimators", "integral", "--grid", "theta1=0.5,theta2=0.8,phi1=0.5",
      "--duration", "6",        "--quiet"};
  auto with = [&](std::vector<std::string> extra, const char* out) {
    std::vector<std::string> args = base;
    args.insert(args.end(), extra.begin(), extra.end());
    args.insert(args.end(), {"--out", path(out)});
    return run(args);
  };
  const Outcome on = with({"--shaping", "on"}, "on.csv");
  const Outcome off = with({"--shaping", "off", "--anti-windup", "off"}, "off.csv");
  ASSERT_EQ(on.exit_code, 0) << on.log;
  ASSERT_EQ(off.exit_code, 0) << off.log;
  EXPECT_EQ(on.summary["shaping"], true);
  EXPECT_EQ(on.summary["anti_windup"], true);  // fma-2's default
  EXPECT_EQ(off.summary["shaping"], false);
  EXPECT_EQ(off.summary["anti_windup"], false);
  EXPECT_NE(slurp(path("on.csv")), slurp(path("off.csv")));
}

// The script of --emit-slurm, run as Slurm would run it: a stand-in sbatch on PATH runs each
// array task with its SLURM_ARRAY_TASK_ID, then the dependent merge job. The merged CSV is the
// unsharded run's.
TEST_F(SweepCli, SlurmScriptRunsTheShardsAndTheMerge) {
  std::vector<std::string> args = small_grid(1.0);
  for (const std::string& a : {std::string("--out"), path("slurm.csv"), std::string("--emit-slurm"), path("job.sh"),
                               std::string("--shards"), std::string("3")})
    args.push_back(a);
  const Outcome o = run(args);
  ASSERT_EQ(o.exit_code, 0) << o.log;
  const std::string script = slurp(path("job.sh"));
  EXPECT_THAT(script, HasSubstr("#SBATCH --array=0-2\n"));
  EXPECT_THAT(script, HasSubstr("--shard \"${SLURM_ARRAY_TASK_ID}/3\""));
  EXPECT_THAT(script, HasSubstr("--dependency=afterok:"));
  EXPECT_THAT(script, HasSubstr(" sweep-merge "));
  EXPECT_THAT(script, HasSubstr("slurm.shard2.csv --runs 8"));

  {
    std::ofstream sbatch(path("sbatch"));
    sbatch << "#!/bin/bash\n"
              "# Stand-in for Slurm's sbatch: the job script from stdin, every array task in turn.\n"
              "set -euo pipefail\n"
              "job=$(mktemp)\ncat > \"$job\"\n"
              "range=$(sed -n 's/^#SBATCH --array=//p' \"$job\")\n"
              "if [[ -n \"$range\" ]]; then\n"
              "  for ((i = ${range%-*}; i <= ${range#*-}; i++)); do SLURM_ARRAY_TASK_ID=$i bash \"$job\"; done\n"
              "else\n"
              "  bash \"$job\"\n"
              "fi\n"
              "rm -f \"$job\"\necho 4242\n";
  }
  fs::permissions(path("sbatch"), fs::perms::owner_all);
  std::vector<std::string> bash = {"/bin/bash", "-c", "PATH=" + dir_.path().string() + ":$PATH bash " + path("job.sh")};
  testing::ChildProcess job(bash, dir_.file("job.log"));
  const int status = job.wait();
  ASSERT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << job.log_text();

  std::vector<std::string> full = small_grid(1.0);
  for (const std::string& a : {std::string("--out"), path("full.csv"), std::string("--quiet")}) full.push_back(a);
  ASSERT_EQ(run(full).exit_code, 0);
  EXPECT_EQ(slurp(path("slurm.csv")), slurp(path("full.csv")));
}

}  // namespace
}  // namespace softarm
