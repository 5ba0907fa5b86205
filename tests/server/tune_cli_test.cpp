// `softarm tune` as a user runs it (the real binary): the files of --out, the printed result, and
// usage errors (exit 2).
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include <opencv2/imgcodecs.hpp>

#include "tests/server/serve_support.hpp"
#include "tests/temp_dir.hpp"

namespace softarm {
namespace {

namespace fs = std::filesystem;
using Json = nlohmann::json;

struct Outcome {
  int exit_code = -1;
  std::string output;  // stdout and stderr
};

Outcome tune(const testing::TempDir& dir, std::vector<std::string> args) {
  args.insert(args.begin(), {SOFTARM_BIN, "tune"});
  testing::ChildProcess child(args, dir.file("tune.log"));
  const int status = child.wait();
  Outcome o;
  if (WIFEXITED(status)) o.exit_code = WEXITSTATUS(status);
  o.output = child.log_text();
  return o;
}

TEST(TuneCli, WritesTheResultTheStabilityReportAndTheOverlay) {
  const testing::TempDir dir("softarm-tune-cli");
  const fs::path out = dir.path() / "result";
  {
    std::ofstream targets(dir.file("targets.csv"));
    targets << "x_m,y_m,z_m\n0.3,0.9,0\n0.6,0.7,0\n";  // paper-sim's planar arm of 1 m reaches both
  }
  const Outcome o = tune(dir, {"--preset", "paper-sim", "--targets", dir.file("targets.csv").string(), "--duration",
                               "20", "--budget", "8", "--jobs", "2", "--out", out.string()});
  ASSERT_EQ(o.exit_code, 0) << o.output;
  EXPECT_NE(o.output.find("tune: round"), std::string::npos) << "progress bar on stderr";
  EXPECT_NE(o.output.find("tuned gains"), std::string::npos);
  EXPECT_NE(o.output.find("\"sigma_min\""), std::string::npos) << "the check-gains JSON of the tuned gains";

  const Json result = Json::parse(std::ifstream(out / "tune.json"));
  EXPECT_EQ(result["preset"], "paper-sim");
  EXPECT_EQ(result["estimator"], "integral");
  EXPECT_LE(result["runs"].get<int>(), 8);
  EXPECT_LE(result["cost"].get<double>(), result["preset_cost"].get<double>());
  EXPECT_TRUE(result["stability"]["ok"].get<bool>());
  EXPECT_EQ(result["stability"]["preset"], "paper-sim");
  EXPECT_EQ(result["stability"]["gains"], result["gains"]);
  ASSERT_EQ(result["before_after"].size(), 2u);
  for (const Json& row : result["before_after"]) {
    for (const char* key : {"settle_s", "overshoot_pct", "final_error_m", "effort_u2_s", "cost"}) {
      EXPECT_TRUE(row["before"].contains(key)) << key;
      EXPECT_TRUE(row["after"].contains(key)) << key;
    }
  }
  EXPECT_NEAR(result["before_after"][0]["target_m"][0].get<double>(), 0.3, 1e-9);

  const cv::Mat png = cv::imread((out / "tune.png").string(), cv::IMREAD_COLOR);
  ASSERT_FALSE(png.empty()) << "tune.png is not an image";
  EXPECT_EQ(png.cols, 1200);
}

TEST(TuneCli, UsageErrorsExit2) {
  const testing::TempDir dir("softarm-tune-cli");
  {
    std::ofstream targets(dir.file("two.csv"));
    targets << "x_m,y_m,z_m\n0.3,0.9,0\n0.6,0.7,0\n";
  }
  const std::vector<std::pair<std::vector<std::string>, std::string>> cases = {
      {{"--preset", "paper-sim", "--estimator", "kalman"},
       "unknown estimator 'kalman'; estimators: integral, rbfnn, rbfnn-residual, rbfnn-joint"},
      {{"--estimator", "integral"}, "tune needs --preset"},
      {{"--preset", "nope"}, "unknown preset 'nope'"},
      {{"--preset", "paper-sim", "--budget", "0"}, "--budget must be a whole number"},
      {{"--preset", "paper-sim", "--budget", "2.5"}, "--budget must be a whole number"},
      {{"--preset", "paper-sim", "--plan", "p.json", "--targets", "t.csv"}, "exclude each other"},
      {{"--preset", "paper-sim", "--targets", dir.file("two.csv").string(), "--budget", "1"}, "less than one pass"},
      {{"--preset", "paper-sim", "--targets", dir.file("missing.csv").string()}, "cannot read"},
      {{"--preset", "paper-sim", "--targets", dir.file("two.csv").string(), "--budegt", "4"}, "did you mean --budget"},
      {{"--preset", "paper-sim", "--overshoot-weight", "-1"}, "must be >= 0"},
  };
  for (const auto& [args, message] : cases) {
    const Outcome o = tune(dir, args);
    EXPECT_EQ(o.exit_code, 2) << o.output;
    EXPECT_NE(o.output.find(message), std::string::npos) << o.output;
  }
  {
    std::ofstream far(dir.file("far.csv"));
    far << "x_m,y_m,z_m\n5,5,0\n";
  }
  const Outcome unreachable = tune(dir, {"--preset", "paper-sim", "--targets", dir.file("far.csv").string()});
  EXPECT_EQ(unreachable.exit_code, 2);
  EXPECT_NE(unreachable.output.find("nearest reachable point"), std::string::npos) << unreachable.output;
  const Outcome help = tune(dir, {"--help"});
  EXPECT_EQ(help.exit_code, 0);
  EXPECT_NE(help.output.find("usage: softarm tune"), std::string::npos);
}

}  // namespace
}  // namespace softarm
