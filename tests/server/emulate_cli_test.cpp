// The hardware path as the README tells a user to try it: `softarm emulate` in one process
// writes lab.json, `softarm serve --plant hardware --config` in another drives the emulated
// devices through the real drivers, and a target set over HTTP is reached.
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <thread>

#include "tests/server/serve_support.hpp"
#include "tests/temp_dir.hpp"

namespace softarm {
namespace {

using namespace std::chrono_literals;
using Json = nlohmann::json;
using testing::http;

// `softarm emulate`, stopped with SIGTERM.
struct EmulateProcess {
  pid_t pid = -1;
  explicit EmulateProcess(const std::vector<std::string>& extra, const std::filesystem::path& log) {
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_addopen(&actions, 0, "/dev/null", O_RDONLY, 0);
    posix_spawn_file_actions_addopen(&actions, 1, log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    posix_spawn_file_actions_adddup2(&actions, 1, 2);
    std::vector<std::string> args = {SOFTARM_BIN, "emulate"};
    args.insert(args.end(), extra.begin(), extra.end());
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    if (posix_spawn(&pid, SOFTARM_BIN, &actions, nullptr, argv.data(), environ) != 0) pid = -1;
    posix_spawn_file_actions_destroy(&actions);
  }
  int stop() {
    int status = -1;
    if (pid > 0) {
      ::kill(pid, SIGTERM);
      waitpid(pid, &status, 0);
      pid = -1;
    }
    return status;
  }
  ~EmulateProcess() {
    if (pid > 0) {
      ::kill(pid, SIGKILL);
      waitpid(pid, nullptr, 0);
    }
  }
};

TEST(EmulateCli, ServeOnTheEmulatedLabReachesATargetThroughTheDrivers) {
  testing::TempDir dir("softarm-emulate");
  const auto config = dir.file("lab-emulated.json");
  EmulateProcess emulate({"--preset", "fma-1", "--write-config", config.string()}, dir.file("emulate.log"));
  ASSERT_GT(emulate.pid, 0);
  // Until the whole file is there: it parses.
  Json lab;
  for (int i = 0; i < 200 && lab.is_null(); ++i) {
    std::this_thread::sleep_for(25ms);
    lab = Json::parse(std::ifstream(config), nullptr, false);
    if (lab.is_discarded()) lab = Json();
  }
  ASSERT_FALSE(lab.is_null()) << "softarm emulate wrote no lab.json";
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
  EXPECT_TRUE(WIFEXITED(emulate_status) && WEXITSTATUS(emulate_status) == 0);
}

TEST(EmulateCli, BadOptionsAreRefused) {
  testing::TempDir dir("softarm-emulate");
  EmulateProcess bad({"--tracker", "optitrack"}, dir.file("bad.log"));
  int status = 0;
  waitpid(bad.pid, &status, 0);
  bad.pid = -1;
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 2);
  std::ifstream in(dir.file("bad.log"));
  const std::string text((std::istreambuf_iterator<char>(in)), {});
  EXPECT_NE(text.find("--tracker must be ndi or igtl"), std::string::npos) << text;
}

}  // namespace
}  // namespace softarm
