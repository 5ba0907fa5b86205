// Issue 9 item 1 against a real `softarm serve`: the e-stop, over HTTP and over the WebSocket,
// is answered at once while four large plot renders of a long trial keep the API's workers busy.
#include <gtest/gtest.h>

#include <functional>
#include <thread>
#include <vector>

#include "tests/faults/http_load_support.hpp"
#include "tests/temp_dir.hpp"

namespace softarm::testing {
namespace {

using namespace std::chrono_literals;

// Far above what the e-stop costs (~1 ms idle, tens of ms on a loaded 2-core machine), far
// below a render of the trial (seconds): before the fix, an HTTP e-stop waited for one.
constexpr double kBoundMs = 250.0;

class HttpEstopUnderLoad : public ::testing::Test {
 protected:
  // One long trial (600 k samples) for both tests.
  static void SetUpTestSuite() {
    dir_ = new TempDir("softarm-http-estop");
    trial_made_ = make_long_trial(SOFTARM_BIN, dir_->file("t.db"), 600.0, dir_->file("simulate.log"));
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  void SetUp() override {
    ASSERT_TRUE(trial_made_);
    serve_.emplace(dir_->file("t.db"), dir_->file("serve.log"), std::vector<std::string>{"--preset", "paper-sim"});
    ASSERT_GT(serve_->port, 0) << serve_->log_text();
  }

  // The latencies of e-stops sent while four renders run, until the first of them is done.
  std::vector<double> estops_during_renders(const std::function<TimedEstop()>& estop) {
    PlotRenders renders(serve_->port, 4);
    std::vector<double> ms;
    int failures = 0;
    while (!renders.first_done() && ms.size() < 200) {
      const TimedEstop e = estop();
      failures += !e.ok;
      ms.push_back(e.ms);
      std::this_thread::sleep_for(20ms);
    }
    renders.stop();
    EXPECT_EQ(renders.failed(), 0);
    EXPECT_EQ(failures, 0);
    return ms;
  }

  void expect_estop_mode() {
    const HttpResponse state = http(serve_->port, "GET", "/api/state");
    EXPECT_NE(state.body.find("\"mode\":\"estop\""), std::string::npos) << state.body.substr(0, 200);
  }

  static TempDir* dir_;
  static bool trial_made_;
  std::optional<ServeProcess> serve_;
};

TempDir* HttpEstopUnderLoad::dir_ = nullptr;
bool HttpEstopUnderLoad::trial_made_ = false;

TEST_F(HttpEstopUnderLoad, HttpEstopIsAnsweredWhileFourLargePlotsRender) {
  ASSERT_TRUE(http_estop(serve_->port).ok);  // idle, first
  const std::vector<double> ms = estops_during_renders([&] { return http_estop(serve_->port); });
  EXPECT_LT(percentile(ms, 1.0), kBoundMs) << ms.size() << " e-stops, p50 " << percentile(ms, 0.5) << " ms";
  EXPECT_GE(ms.size(), 3u) << "too few e-stops landed inside the renders to mean anything";
  expect_estop_mode();
}

TEST_F(HttpEstopUnderLoad, WebSocketEstopIsAnsweredWhileFourLargePlotsRender) {
  WsEstop ws(serve_->port);
  ASSERT_TRUE(ws.connected());
  ASSERT_TRUE(ws.estop().ok);  // idle, first
  const std::vector<double> ms = estops_during_renders([&] { return ws.estop(); });
  EXPECT_LT(percentile(ms, 1.0), kBoundMs) << ms.size() << " e-stops, p50 " << percentile(ms, 0.5) << " ms";
  EXPECT_GE(ms.size(), 3u) << "too few e-stops landed inside the renders to mean anything";
  expect_estop_mode();
}

}  // namespace
}  // namespace softarm::testing
