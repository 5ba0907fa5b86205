// SIGTERM while the server runs a tune (POST /api/tune): the tune's workers stop at their next
// simulated second, and the process exits cleanly (status 0), as soon as without a tune.
#include <gtest/gtest.h>

#include <signal.h>
#include <sys/wait.h>

#include <unistd.h>

#include <chrono>
#include <fstream>
#include <sstream>
#include <string>

#include "tests/faults/fault_support.hpp"
#include "tests/temp_dir.hpp"

namespace softarm {
namespace {

using namespace std::chrono_literals;
using testing::Json;
using testing::wait_until;

// User and system CPU time of a process so far (/proc/PID/stat), 0 if it cannot be read.
double cpu_seconds(pid_t pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/stat");
  std::string text((std::istreambuf_iterator<char>(in)), {});
  const std::size_t close = text.rfind(')');  // the command name may hold spaces
  if (close == std::string::npos) return 0.0;
  std::istringstream fields(text.substr(close + 2));
  std::string field;
  double ticks = 0.0;
  for (int i = 3; i <= 15 && fields >> field; ++i)
    if (i == 14 || i == 15) ticks += std::stod(field);  // utime, stime
  return ticks / static_cast<double>(sysconf(_SC_CLK_TCK));
}

TEST(TuneShutdown, SigtermDuringATuneStopsItAndExitsCleanly) {
  const testing::TempDir dir("softarm-fault");
  testing::ServeProcess server(dir.file("trials.db"), dir.file("serve.log"), {"--preset", "fma-1"});
  ASSERT_GT(server.port, 0) << server.log_text();
  // Long runs (600 simulated s each) and a large budget: without the cancel flag the stop would
  // wait minutes for the runs under way.
  const auto started = testing::http(server.port, "POST", "/api/tune", R"({"budget": 5000, "duration_s": 600})");
  ASSERT_EQ(started.status, 202) << started.body;
  const Json tune = Json::parse(testing::http(server.port, "GET", "/api/tune").body, nullptr, false);
  ASSERT_EQ(tune["status"], "running") << tune.dump();
  // The runs are under way once the process has burnt 2 s of CPU (the loop alone takes a few %).
  ASSERT_TRUE(wait_until([&] { return cpu_seconds(server.pid) > 2.0; }, 30s)) << server.log_text();
  const auto t0 = std::chrono::steady_clock::now();
  ::kill(server.pid, SIGTERM);
  const int status = testing::wait_exit(server, 30s);
  const auto took = std::chrono::steady_clock::now() - t0;
  ASSERT_NE(status, -1) << "still running 30 s after SIGTERM: " << server.log_text();
  ASSERT_TRUE(WIFEXITED(status)) << server.log_text();
  EXPECT_EQ(WEXITSTATUS(status), 0) << server.log_text();
  // A 600 s fma-1 run takes tens of seconds of CPU; a cancelled one ends within a simulated second.
  EXPECT_LT(took, 10s) << server.log_text();
}

}  // namespace
}  // namespace softarm
