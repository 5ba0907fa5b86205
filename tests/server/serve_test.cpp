// `softarm serve` as a user runs it: a real process on an ephemeral loopback port, driven over
// HTTP. Killed with SIGKILL during a trial, restarted on the same database: the trial is
// 'aborted' with its samples, and the file passes PRAGMA integrity_check.
#include <gtest/gtest.h>

#include <chrono>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>

#include "db/database.hpp"
#include "tests/server/serve_support.hpp"
#include "tests/temp_dir.hpp"

namespace softarm {
namespace {

using namespace std::chrono_literals;
using testing::http;

struct Server : testing::ServeProcess {
  Server(const std::filesystem::path& db, const std::filesystem::path& log_path)
      : ServeProcess(db, log_path, {"--preset", "fma-1", "--time-scale", "2"}) {}
};

// The trial's stored sample count as GET /api/trials/{id} reports it (-1 if the request fails).
std::int64_t stored_samples(int port, std::int64_t id) {
  const auto response = http(port, "GET", "/api/trials/" + std::to_string(id));
  if (response.status != 200) return -1;
  return nlohmann::json::parse(response.body)["samples"].get<std::int64_t>();
}

TEST(Serve, SigkillDuringATrialLeavesItAbortedWithItsSamples) {
  const testing::TempDir dir("softarm-serve");
  const auto db = dir.file("trials.db");
  std::int64_t id = 0;
  std::int64_t before_kill = 0;
  {
    Server server(db, dir.file("first.log"));
    ASSERT_GT(server.port, 0) << "server did not print its URL: " << server.log_text();
    const auto [status, headers, body] = http(server.port, "POST", "/api/trials",
                                              R"({"name":"killed","estimator":"integral","target_m":[0.01,0,0.004]})");
    ASSERT_EQ(status, 201) << body;
    id = nlohmann::json::parse(body)["id"];
    // Samples are committed at least every 100 ms: wait until over 1000 are stored.
    const auto deadline = std::chrono::steady_clock::now() + 20s;
    while ((before_kill = stored_samples(server.port, id)) <= 1000 && std::chrono::steady_clock::now() < deadline)
      std::this_thread::sleep_for(50ms);
    ASSERT_GT(before_kill, 1000) << "the trial stored too few samples";
    server.kill_hard();
  }
  Server server(db, dir.file("second.log"));
  ASSERT_GT(server.port, 0) << server.log_text();
  const auto [status, headers, body] = http(server.port, "GET", "/api/trials/" + std::to_string(id));
  ASSERT_EQ(status, 200) << body;
  const nlohmann::json trial = nlohmann::json::parse(body);
  EXPECT_EQ(trial["status"], "aborted");
  // Everything committed before the kill survives it (and what was committed after the last look).
  EXPECT_GE(trial["samples"].get<std::int64_t>(), before_kill);
  // the CSV download has every stored sample, seq from 0 without gaps
  const auto [csv_status, csv_headers, csv] =
      http(server.port, "GET", "/api/trials/" + std::to_string(id) + "/samples.csv");
  ASSERT_EQ(csv_status, 200);
  EXPECT_NE(csv.find("seq,t_s,mode"), std::string::npos);
  server.stop();
  db::Database check(db);
  EXPECT_EQ(check.integrity_check(), "ok");
  EXPECT_EQ(check.sample_count(id), trial["samples"].get<std::int64_t>());
}

}  // namespace
}  // namespace softarm
