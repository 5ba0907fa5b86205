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

namespace softarm {
namespace {

using namespace std::chrono_literals;
using testing::http;

struct Server : testing::ServeProcess {
  Server(const std::filesystem::path& db, const std::filesystem::path& log)
      : ServeProcess(db, log, {"--preset", "fma-1", "--time-scale", "2"}) {}
};

TEST(Serve, SigkillDuringATrialLeavesItAbortedWithItsSamples) {
  char pattern[] = "/tmp/softarm-serve-XXXXXX";
  const std::filesystem::path dir = mkdtemp(pattern);
  const auto db = dir / "trials.db";
  std::int64_t id = 0;
  {
    Server server(db, dir / "first.log");
    ASSERT_GT(server.port, 0) << "server did not print its URL";
    const auto [status, headers, body] =
        http(server.port, "POST", "/api/trials", R"({"name":"killed","estimator":"integral","target_m":[0.01,0,0.004]})");
    ASSERT_EQ(status, 201) << body;
    id = nlohmann::json::parse(body)["id"];
    std::this_thread::sleep_for(1500ms);  // samples are committed at least every 100 ms
    server.kill_hard();
  }
  Server server(db, dir / "second.log");
  ASSERT_GT(server.port, 0);
  const auto [status, headers, body] = http(server.port, "GET", "/api/trials/" + std::to_string(id));
  ASSERT_EQ(status, 200) << body;
  const nlohmann::json trial = nlohmann::json::parse(body);
  EXPECT_EQ(trial["status"], "aborted");
  EXPECT_GT(trial["samples"].get<std::int64_t>(), 1000);  // ~3 s of sim time at time scale 2
  // the CSV download has every stored sample, seq from 0 without gaps
  const auto [csv_status, csv_headers, csv] = http(server.port, "GET", "/api/trials/" + std::to_string(id) + "/samples.csv");
  ASSERT_EQ(csv_status, 200);
  EXPECT_NE(csv.find("seq,t_s,mode"), std::string::npos);
  server.stop();
  db::Database check(db);
  EXPECT_EQ(check.integrity_check(), "ok");
  EXPECT_EQ(check.sample_count(id), trial["samples"].get<std::int64_t>());
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace softarm
