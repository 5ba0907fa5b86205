// Issue 9, item 6: stopping a long trial. Its metrics are accumulated while it runs, so the stop
// answers within a second whatever its length, and events (an e-stop right after the stop) reach
// clients at once instead of waiting behind the trial's bookkeeping.
#include <gtest/gtest.h>

#include <chrono>
#include <future>
#include <string>

#include "tests/faults/fault_support.hpp"
#include "tests/server/ws_client.hpp"
#include "tests/temp_dir.hpp"

namespace softarm {
namespace {

using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;
using testing::Json;
using testing::wait_until;

TEST(LongTrial, StopAnswersWithinASecondAndEventsDoNotWaitBehindIt) {
  const testing::TempDir dir("softarm-fault");
  testing::ServeProcess server(dir.file("trials.db"), dir.file("serve.log"),
                               {"--preset", "fma-1", "--time-scale", "50"});
  ASSERT_GT(server.port, 0) << server.log_text();
  // 300k stored samples: a pass over them at a trial's end took about 2 s.
  constexpr std::int64_t kSamples = 300000;
  const std::int64_t id = testing::start_logged_trial(server.port, kSamples, 60s);
  ASSERT_GT(id, 0) << server.log_text();

  testing::WsClient client;
  ASSERT_EQ(client.connect(static_cast<std::uint16_t>(server.port), std::string("/ws?token=") + testing::kServeToken),
            101u);
  ASSERT_TRUE(client.read_type("hello"));

  const auto stop_sent = Clock::now();
  auto stop = std::async(std::launch::async, [&] {
    const testing::JsonResponse r =
        testing::http_json(server.port, "POST", "/api/trials/" + std::to_string(id) + "/stop");
    return std::make_pair(r, Clock::now());
  });
  // Once the loop has ended the trial (its bookkeeping follows), an e-stop.
  ASSERT_TRUE(
      wait_until([&] { return testing::http_json(server.port, "GET", "/api/state").body["trial_id"].is_null(); }, 5s));
  const auto estop_sent = Clock::now();
  EXPECT_EQ(testing::http_json(server.port, "POST", "/api/estop").status, 200);
  std::optional<Json> estop_event;
  while (!estop_event) {
    std::optional<Json> event = client.read_type("event", 5s);
    if (!event) break;
    if ((*event)["event"] == "estop") estop_event = event;
  }
  const auto estop_seen = Clock::now();
  ASSERT_TRUE(estop_event) << "no e-stop event";
  EXPECT_LT(estop_seen - estop_sent, 500ms) << "the e-stop event waited behind the trial's end";

  const auto [stopped, stop_answered] = stop.get();
  ASSERT_EQ(stopped.status, 200) << stopped.body.dump();
  EXPECT_LT(stop_answered - stop_sent, 1s);
  EXPECT_EQ(stopped.body["status"], "stopped");
  const Json& metrics = stopped.body["metrics"];
  ASSERT_TRUE(metrics.is_object()) << stopped.body.dump();
  EXPECT_GE(metrics["samples"].get<std::int64_t>(), kSamples);
  // The answer does not wait for all of the writer's backlog (at most 500 ms); every sample the
  // loop made is stored or counted as dropped soon after.
  const std::int64_t made = metrics["samples"].get<std::int64_t>();
  EXPECT_LE(stopped.body["samples"].get<std::int64_t>() + stopped.body["dropped_samples"].get<std::int64_t>(), made);
  EXPECT_TRUE(wait_until(
      [&] {
        const Json t = testing::trial_of(server.port, id);
        return t["samples"].get<std::int64_t>() + t["dropped_samples"].get<std::int64_t>() == made;
      },
      10s))
      << testing::trial_of(server.port, id).dump();
  EXPECT_FALSE(metrics["x"]["rmse_m"].is_null());
  EXPECT_EQ(WEXITSTATUS(server.stop()), 0);
}

}  // namespace
}  // namespace softarm
