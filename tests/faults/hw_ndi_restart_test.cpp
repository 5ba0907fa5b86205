// Issue 9, item 11, against real `softarm serve --plant hardware` processes one after another on
// the same (emulated, line-speed strict) Aurora: a server used to stop with TSTOP: only, leaving
// the device at 115200, and the next one looked for it at 9600 only, so every restart after a
// session failed. Now a clean stop puts it back at 9600 (COMM:00000), and a start finds it where
// it is, also where a SIGKILLed server left it: tracking at 115200.
#include <gtest/gtest.h>

#include <signal.h>
#include <sys/wait.h>

#include <chrono>
#include <string>
#include <vector>

#include "tests/faults/hw_lab.hpp"

namespace softarm {
namespace {

using namespace std::chrono_literals;
using testing::ServedLab;
using Json = nlohmann::json;

// The commands the device understood from index `from` on, without the TX polls.
std::vector<hardware::NdiEmulatorCommand> setup_commands(const hardware::NdiEmulator& ndi, std::size_t from) {
  std::vector<hardware::NdiEmulatorCommand> out;
  const auto log = ndi.commands();
  for (std::size_t i = from; i < log.size(); ++i)
    if (log[i].text != "TX:0001") out.push_back(log[i]);
  return out;
}

TEST(HwNdiRestart, ServerAfterServerOnTheSameAurora) {
  ServedLab rig("fma-1");
  const auto tracking_ok = [](const Json& s) { return ServedLab::frames_fresh(s) && ServedLab::idle_and_ok(s); };

  for (int session = 1; session <= 2; ++session) {
    SCOPED_TRACE("clean session " + std::to_string(session));
    ASSERT_TRUE(rig.serve()) << "the server did not come up: " << rig.server().log_text();
    ASSERT_TRUE(rig.wait_state(tracking_ok, 5s)) << rig.last_state().dump();
    EXPECT_EQ(rig.ndi().baud(), 115200u);
    const std::size_t before = rig.ndi().commands().size();
    const int status = rig.server().stop();
    EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << rig.server().log_text();
    const auto end = setup_commands(rig.ndi(), before);
    ASSERT_GE(end.size(), 2u);
    EXPECT_EQ(end[end.size() - 2].text, "TSTOP:");
    EXPECT_EQ(end.back().text, "COMM:00000");
    EXPECT_EQ(rig.ndi().baud(), 9600u);
    EXPECT_FALSE(rig.ndi().tracking());
  }

  // A server killed while tracking leaves the device tracking at 115200.
  ASSERT_TRUE(rig.serve()) << rig.server().log_text();
  ASSERT_TRUE(rig.wait_state(tracking_ok, 5s)) << rig.last_state().dump();
  rig.server().kill_hard();
  EXPECT_TRUE(rig.ndi().tracking());
  EXPECT_EQ(rig.ndi().baud(), 115200u);

  const std::size_t before = rig.ndi().commands().size();
  ASSERT_TRUE(rig.serve()) << "no start after a crash: " << rig.server().log_text();
  ASSERT_TRUE(rig.wait_state(tracking_ok, 5s)) << rig.last_state().dump();
  // Found at 115200, reset there, initialised at 9600.
  const auto start = setup_commands(rig.ndi(), before);
  ASSERT_GE(start.size(), 4u);
  EXPECT_EQ(start[0].text, "VER:4");
  EXPECT_EQ(start[0].baud, 115200u);
  EXPECT_EQ(start[1].text, "INIT:");
  EXPECT_EQ(start[2].text, "RESET ");
  EXPECT_EQ(start[2].baud, 115200u);
  EXPECT_EQ(start[3].text, "INIT:");
  EXPECT_EQ(start[3].baud, 9600u);
  const auto trial = rig.post("/api/trials", Json{{"name", "after a crash"}, {"estimator", "integral"}}.dump());
  EXPECT_EQ(trial.status, 201) << trial.body;
  const int status = rig.server().stop();
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << rig.server().log_text();
  EXPECT_EQ(rig.ndi().baud(), 9600u);
}

}  // namespace
}  // namespace softarm
