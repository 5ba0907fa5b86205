// POST/GET/DELETE /api/tune against a real `softarm serve`: a background tune on a simulated copy
// of the preset, one at a time, for the lease holder only, cancellable, that never changes the
// loop's gains; its result is applied like any gains (PUT /api/gains).
#include <gtest/gtest.h>

#include <chrono>
#include <string>
#include <thread>

#include "tests/server/serve_support.hpp"
#include "tests/server/ws_client.hpp"
#include "tests/temp_dir.hpp"

namespace softarm {
namespace {

using Json = nlohmann::json;
using namespace std::chrono_literals;

Json body_of(const testing::HttpResponse& r) { return Json::parse(r.body, nullptr, false); }

// Polls GET /api/tune until its status is not "running" (or the time is up); the last answer.
Json wait_for_end(int port, std::chrono::seconds limit, std::size_t* progress_seen = nullptr) {
  const auto deadline = std::chrono::steady_clock::now() + limit;
  Json status;
  while (std::chrono::steady_clock::now() < deadline) {
    status = body_of(testing::http(port, "GET", "/api/tune"));
    if (progress_seen != nullptr && status.contains("progress"))
      *progress_seen = std::max(*progress_seen, status["progress"]["runs_done"].get<std::size_t>());
    if (status["status"] != "running") return status;
    std::this_thread::sleep_for(50ms);
  }
  return status;
}

class TuneHttp : public ::testing::Test {
 protected:
  testing::TempDir dir_{"softarm-tune-http"};
  testing::ServeProcess server_{dir_.file("t.db"), dir_.file("serve.log"), {"--preset", "paper-sim"}};
};

TEST_F(TuneHttp, StartsReportsProgressAndResultsWithoutTouchingTheLoop) {
  ASSERT_GT(server_.port, 0) << server_.log_text();
  const int port = server_.port;
  EXPECT_EQ(body_of(testing::http(port, "GET", "/api/tune"))["status"], "idle");
  const Json config_before = body_of(testing::http(port, "GET", "/api/config"));

  const auto started = testing::http(port, "POST", "/api/tune", R"({"budget": 10, "duration_s": 20})");
  ASSERT_EQ(started.status, 202) << started.body;
  EXPECT_EQ(body_of(started)["status"], "running");
  std::size_t progress = 0;
  const Json done = wait_for_end(port, 120s, &progress);
  ASSERT_EQ(done["status"], "done") << done.dump();
  EXPECT_GT(progress + done["progress"]["runs_done"].get<std::size_t>(), 0u);
  const Json& result = done["result"];
  EXPECT_EQ(result["preset"], "paper-sim");
  EXPECT_LE(result["runs"].get<int>(), 10);
  EXPECT_LE(result["cost"].get<double>(), result["preset_cost"].get<double>());
  EXPECT_TRUE(result["stability"]["ok"].get<bool>());
  EXPECT_EQ(result["before_after"].size(), 2u);  // paper-sim's default targets

  // The loop's gains are what they were: a tune only proposes.
  const Json config_after = body_of(testing::http(port, "GET", "/api/config"));
  EXPECT_EQ(config_after["gains"], config_before["gains"]);
  EXPECT_EQ(body_of(testing::http(port, "GET", "/api/stability"))["ok"], true);

  // Applied as any gains: the existing path with its stability check.
  const auto applied = testing::http(port, "PUT", "/api/gains", result["gains"].dump());
  ASSERT_EQ(applied.status, 200) << applied.body;
  EXPECT_EQ(body_of(applied)["forced"], false);
  EXPECT_EQ(body_of(testing::http(port, "GET", "/api/config"))["gains"], result["gains"]);
}

TEST_F(TuneHttp, OneAtATimeCancellableAndForTheLeaseHolderOnly) {
  ASSERT_GT(server_.port, 0) << server_.log_text();
  const int port = server_.port;
  EXPECT_EQ(testing::http(port, "POST", "/api/tune", R"({"budget": 0})").status, 422);
  EXPECT_EQ(testing::http(port, "POST", "/api/tune", R"({"estimator": "kalman"})").status, 422);
  EXPECT_EQ(testing::http(port, "POST", "/api/tune", R"({"targets_m": [[5, 5, 0]]})").status, 422);
  EXPECT_EQ(testing::http(port, "POST", "/api/tune", R"({"bogus": 1})").status, 400);
  EXPECT_EQ(testing::http(port, "DELETE", "/api/tune").status, 409);  // nothing to cancel
  EXPECT_EQ(testing::http(port, "POST", "/api/tune", "{}", "").status, 401);

  const auto long_one = testing::http(port, "POST", "/api/tune", R"({"budget": 4000})");
  ASSERT_EQ(long_one.status, 202) << long_one.body;
  const auto second = testing::http(port, "POST", "/api/tune", "{}");
  EXPECT_EQ(second.status, 409) << second.body;
  EXPECT_EQ(body_of(second)["error"]["code"], "tune_running");

  // Another operator takes the lease: control requests without it are refused, reads are not.
  testing::WsClient op;
  ASSERT_EQ(op.connect(static_cast<std::uint16_t>(port), std::string("/ws?token=") + testing::kServeToken), 101u);
  op.send(server::Json{{"type", "acquire"}, {"id", 1}});
  const std::optional<server::Json> lease = op.read_type("lease");
  ASSERT_TRUE(lease);
  ASSERT_TRUE((*lease)["granted"].get<bool>());
  const auto refused = testing::http(port, "DELETE", "/api/tune");
  EXPECT_EQ(refused.status, 409);
  EXPECT_EQ(body_of(refused)["error"]["code"], "lease_held");
  EXPECT_EQ(testing::http(port, "POST", "/api/tune", "{}").status, 409);
  EXPECT_EQ(body_of(testing::http(port, "GET", "/api/tune"))["status"], "running");
  op.send(server::Json{{"type", "release"}, {"id", 2}});
  ASSERT_TRUE(op.read_type("ack"));

  const auto cancelling = testing::http(port, "DELETE", "/api/tune");
  ASSERT_EQ(cancelling.status, 202) << cancelling.body;
  const auto t0 = std::chrono::steady_clock::now();
  const Json ended = wait_for_end(port, 30s);
  EXPECT_EQ(ended["status"], "cancelled") << ended.dump();
  EXPECT_LT(std::chrono::steady_clock::now() - t0, 10s);  // within a simulated second of each run
  EXPECT_LT(ended["progress"]["runs_done"].get<int>(), 4000);

  // Once it has ended, another may start.
  const auto again = testing::http(port, "POST", "/api/tune", R"({"budget": 2, "duration_s": 5})");
  EXPECT_EQ(again.status, 202) << again.body;
  EXPECT_EQ(wait_for_end(port, 60s)["status"], "done");
}

}  // namespace
}  // namespace softarm
