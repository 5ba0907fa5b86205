// The hardware path as the README tells a user to try it: `softarm emulate` in one process
// writes lab.json, `softarm serve --plant hardware --config` in another drives the emulated
// devices through the real drivers, and a target set over HTTP is reached.
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "tests/server/serve_support.hpp"
#include "tests/temp_dir.hpp"

namespace softarm {
namespace {

using namespace std::chrono_literals;
using Json = nlohmann::json;
using testing::http;

TEST(EmulateCli, ServeOnTheEmulatedLabReachesATargetThroughTheDrivers) {
  testing::TempDir dir("softarm-emulate");
  const auto config = dir.file("lab-emulated.json");
  testing::EmulateProcess emulate(config, dir.file("emulate.log"), {"--preset", "fma-1"});
  ASSERT_GT(emulate.pid, 0);
  const Json& lab = emulate.lab;
  ASSERT_FALSE(lab.is_null()) << "softarm emulate wrote no lab.json: " << emulate.log_text();
  EXPECT_EQ(lab["tracker"]["driver"], "ndi");
  EXPECT_EQ(lab["pressure"]["channels"].size(), 3u);

  testing::ServeProcess serve(dir.file("trials.db"), dir.file("serve.log"),
                              {"--plant", "hardware", "--preset", "fma-1", "--config", config.string()});
  ASSERT_GT(serve.port, 0) << serve.log_text();
  const Json health = Json::parse(http(serve.port, "GET", "/api/health").body);
  EXPECT_EQ(health["plant"], "hardware");
  const Json target = Json::array({0.010, 0.0, 0.004});  // fma-1 regulates x and z
  const auto set = http(serve.port, "POST", "/api/target", Json{{"target_m", target}}.dump());
  ASSERT_EQ(set.status, 200) << set.body;
  bool reached = false;
  Json state;
  for (int i = 0; i < 300 && !reached; ++i) {
    std::this_thread::sleep_for(50ms);
    state = Json::parse(http(serve.port, "GET", "/api/state").body);
    const double dx = state["tip_m"][0].get<double>() - 0.010;
    const double dz = state["tip_m"][2].get<double>() - 0.004;
    reached = std::hypot(dx, dz) < 1e-3;
  }
  EXPECT_TRUE(reached) << state.dump();
  EXPECT_EQ(state["safety"], "ok");
  EXPECT_TRUE(state["true_tip_m"].is_null());  // the hardware plant knows only what it measures
  const int serve_status = serve.stop();
  EXPECT_TRUE(WIFEXITED(serve_status) && WEXITSTATUS(serve_status) == 0) << serve.log_text();
  const int emulate_status = emulate.stop();
  EXPECT_TRUE(WIFEXITED(emulate_status) && WEXITSTATUS(emulate_status) == 0) << emulate.log_text();
}

TEST(EmulateCli, BadOptionsAreRefused) {
  testing::TempDir dir("softarm-emulate");
  testing::ChildProcess bad({SOFTARM_BIN, "emulate", "--tracker", "optitrack"}, dir.file("bad.log"));
  ASSERT_GT(bad.pid, 0);
  const int status = bad.wait();
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 2) << status;
  const std::string text = bad.log_text();
  EXPECT_NE(text.find("--tracker must be ndi or igtl"), std::string::npos) << text;
}

}  // namespace
}  // namespace softarm
