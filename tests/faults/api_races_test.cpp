// Issue 9, items 7 and 9 against a real `softarm serve`: a trial shorter than half a tick still
// ends (it used to round to 0 ticks, which means "until stopped"), and gains changed by clients
// at once are all kept (the merge, the command to the loop and the record happen under one lock).
#include <gtest/gtest.h>

#include <chrono>
#include <future>
#include <string>
#include <vector>

#include "tests/faults/fault_support.hpp"
#include "tests/temp_dir.hpp"

namespace softarm {
namespace {

using namespace std::chrono_literals;
using testing::Json;
using testing::wait_until;

TEST(TinyDuration, ATrialShorterThanHalfATickRunsOneTickAndEnds) {
  const testing::TempDir dir("softarm-fault");
  testing::ServeProcess server(dir.file("trials.db"), dir.file("serve.log"), {"--preset", "fma-1"});
  ASSERT_GT(server.port, 0) << server.log_text();
  for (const char* duration : {"0.0002", "1e-9"}) {
    const std::int64_t id = testing::start_trial(
        server.port, std::string(R"({"name":"tiny","estimator":"integral","duration_s":)") + duration + "}");
    ASSERT_GT(id, 0) << duration;
    ASSERT_TRUE(wait_until([&] { return testing::trial_of(server.port, id)["status"] == "completed"; }, 5s))
        << duration << ": " << testing::trial_of(server.port, id).dump();
    EXPECT_EQ(testing::trial_of(server.port, id)["samples"], 1);
  }
}

TEST(GainsRace, ConcurrentChangesOfDifferentGainsAreAllKept) {
  const testing::TempDir dir("softarm-fault");
  testing::ServeProcess server(dir.file("trials.db"), dir.file("serve.log"), {"--preset", "fma-1"});
  ASSERT_GT(server.port, 0) << server.log_text();
  const std::vector<std::string> names = {"kp", "km", "kv", "alpha", "ki"};
  for (int round = 0; round < 40; ++round) {
    // Each client changes one gain, all at once; with "force" so no value is refused.
    std::vector<std::future<int>> puts;
    for (std::size_t g = 0; g < names.size(); ++g) {
      const double value = 0.5 + 0.01 * round + 0.1 * static_cast<double>(g);
      puts.push_back(std::async(std::launch::async, [&, g, value] {
        return testing::http_json(server.port, "PUT", "/api/gains", Json{{names[g], value}, {"force", true}}.dump())
            .status;
      }));
    }
    for (auto& p : puts) ASSERT_EQ(p.get(), 200);
    const Json gains = testing::http_json(server.port, "GET", "/api/config").body["gains"];
    for (std::size_t g = 0; g < names.size(); ++g) {
      const double value = 0.5 + 0.01 * round + 0.1 * static_cast<double>(g);
      ASSERT_DOUBLE_EQ(gains[names[g]].get<double>(), value)
          << "round " << round << ": " << names[g] << " lost in " << gains.dump();
    }
  }
}

// A trial the loop does not take (its command ring is full) is answered 503 and leaves no row
// behind: it used to stay 'running', and every later start got 409.
TEST(RefusedStart, AFullCommandRingLeavesNoRunningTrial) {
  const testing::TempDir dir("softarm-fault");
  // One tick a second: the ring of 256 commands fills between two ticks.
  testing::ServeProcess server(dir.file("trials.db"), dir.file("serve.log"),
                               {"--preset", "fma-1", "--time-scale", "0.001"});
  ASSERT_GT(server.port, 0) << server.log_text();
  const std::string rest = testing::http_json(server.port, "GET", "/api/config").body["rest_tip_m"].dump();
  const std::string target = R"({"target_m":)" + rest + "}";
  bool refused = false;
  for (int attempt = 0; attempt < 5 && !refused; ++attempt) {
    // Just after a tick: a second to fill the ring and ask for the trial.
    const std::int64_t seq = testing::http_json(server.port, "GET", "/api/state").body["seq"];
    ASSERT_TRUE(
        wait_until([&] { return testing::http_json(server.port, "GET", "/api/state").body["seq"] != seq; }, 5s));
    for (int i = 0; i < 256; ++i) testing::http(server.port, "POST", "/api/target", target);
    const testing::JsonResponse trial =
        testing::http_json(server.port, "POST", "/api/trials", R"({"name":"refused","estimator":"integral"})");
    if (trial.status == 201) {
      // A tick came in between and drained the ring: end this one and try again.
      ASSERT_EQ(testing::http_json(server.port, "POST", "/api/trials/" + trial.body["id"].dump() + "/stop").status,
                200);
      continue;
    }
    ASSERT_EQ(trial.status, 503) << trial.body.dump();
    EXPECT_EQ(trial.body["error"]["code"], "loop_busy");
    refused = true;
  }
  ASSERT_TRUE(refused) << "the ring never filled";
  const Json trials = testing::http_json(server.port, "GET", "/api/trials").body["trials"];
  ASSERT_TRUE(trials.is_array());
  for (const Json& t : trials) EXPECT_NE(t["status"], "running") << t.dump();
  // Once the loop has taken what was queued, trials start again.
  EXPECT_TRUE(wait_until([&] { return testing::start_trial(server.port) > 0; }, 5s));
}

}  // namespace
}  // namespace softarm
