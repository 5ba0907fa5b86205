// Issue 9, item 3: a full or unwritable disk under a running `softarm serve`. The process stays
// up, the loop keeps control, the e-stop and the API keep answering, the trial ends as 'failed'
// with the reason, trials are refused while the disk is short, and once there is room again the
// trial's end is stored and trials start again.
#include <gtest/gtest.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <string>

#include "db/database.hpp"
#include "tests/faults/fault_support.hpp"
#include "tests/temp_dir.hpp"

namespace softarm {
namespace {

using namespace std::chrono_literals;
using testing::http_json;
using testing::Json;
using testing::wait_until;

// The server answers, the loop runs (its tick count moves) and an e-stop is taken and reset.
void expect_alive_and_in_control(int port) {
  const testing::JsonResponse health = http_json(port, "GET", "/api/health");
  EXPECT_EQ(health.status, 200);
  const std::int64_t ticks = http_json(port, "GET", "/api/state").body["seq"].get<std::int64_t>();
  EXPECT_TRUE(
      wait_until([&] { return http_json(port, "GET", "/api/state").body["seq"].get<std::int64_t>() > ticks + 10; }, 5s))
      << "the control loop stopped ticking";
  const testing::JsonResponse estop = http_json(port, "POST", "/api/estop");
  EXPECT_EQ(estop.status, 200) << estop.body.dump();
  EXPECT_TRUE(wait_until([&] { return http_json(port, "GET", "/api/state").body["mode"] == "estop"; }, 2s));
  EXPECT_EQ(http_json(port, "POST", "/api/estop/reset").body["mode"], "idle");
}

TEST(DiskFull, BelowTheMarginTheTrialEndsFailedAndTrialsAreRefusedUntilThereIsRoom) {
  const testing::TempDir dir("softarm-fault");
  const testing::Tmpfs disk(dir.path() / "disk", 24);
  if (!disk.mounted()) GTEST_SKIP() << "mounting a tmpfs needs root";
  const auto db = dir.path() / "disk" / "trials.db";
  testing::ServeProcess server(db, dir.file("serve.log"),
                               {"--preset", "fma-1", "--time-scale", "5", "--min-free-mb", "8"});
  ASSERT_GT(server.port, 0) << server.log_text();
  const std::int64_t id = testing::start_logged_trial(server.port, 1000);
  ASSERT_GT(id, 0) << "no trial logging";

  // Another program fills the disk to 4 MiB free: below the 8 MiB margin, not yet full.
  testing::fill_disk(dir.path() / "disk" / "filler", 4u << 20);
  ASSERT_TRUE(wait_until([&] { return testing::trial_of(server.port, id)["status"] == "failed"; }, 10s))
      << testing::trial_of(server.port, id).dump();
  const Json trial = testing::trial_of(server.port, id);
  EXPECT_NE(trial["end_reason"].get<std::string>().find("disk space low"), std::string::npos) << trial.dump();
  EXPECT_FALSE(trial["metrics"].is_null());
  EXPECT_EQ(http_json(server.port, "GET", "/api/health").body["storage"]["state"], "low");
  const testing::JsonResponse refused =
      http_json(server.port, "POST", "/api/trials", R"({"name":"refused","estimator":"integral"})");
  EXPECT_EQ(refused.status, 507) << refused.body.dump();
  EXPECT_EQ(refused.body["error"]["code"], "insufficient_storage");
  expect_alive_and_in_control(server.port);

  std::filesystem::remove(dir.path() / "disk" / "filler");
  EXPECT_TRUE(
      wait_until([&] { return http_json(server.port, "GET", "/api/health").body["storage"]["state"] == "ok"; }, 5s));
  const std::int64_t next = testing::start_trial(server.port);
  EXPECT_GT(next, id);
  // A trial whose duration would not fit above the margin is refused before it starts.
  const testing::JsonResponse too_long =
      http_json(server.port, "POST", "/api/trials", R"({"name":"a day","estimator":"integral","duration_s":86400})");
  EXPECT_EQ(too_long.status, 409) << "a trial runs already: " << too_long.body.dump();
  EXPECT_EQ(http_json(server.port, "POST", "/api/trials/" + std::to_string(next) + "/stop").status, 200);
  const testing::JsonResponse day =
      http_json(server.port, "POST", "/api/trials", R"({"name":"a day","estimator":"integral","duration_s":86400})");
  EXPECT_EQ(day.status, 507) << day.body.dump();
  EXPECT_GT(day.body["error"]["needed_bytes"].get<std::uint64_t>(),
            day.body["error"]["free_bytes"].get<std::uint64_t>());
  EXPECT_EQ(WEXITSTATUS(server.stop()), 0) << server.log_text();
  db::Database check(db);
  EXPECT_EQ(check.get_trial(id)->status, db::TrialStatus::kFailed);
  EXPECT_EQ(check.integrity_check(), "ok");
}

TEST(DiskFull, AFullDiskFailsTheTrialAndItsEndIsStoredOnceThereIsRoom) {
  const testing::TempDir dir("softarm-fault");
  const testing::Tmpfs disk(dir.path() / "disk", 24);
  if (!disk.mounted()) GTEST_SKIP() << "mounting a tmpfs needs root";
  const auto db = dir.path() / "disk" / "trials.db";
  // No margin: the disk really fills under the writer.
  testing::ServeProcess server(db, dir.file("serve.log"),
                               {"--preset", "fma-1", "--time-scale", "5", "--min-free-mb", "0"});
  ASSERT_GT(server.port, 0) << server.log_text();
  const std::int64_t id = testing::start_logged_trial(server.port, 1000);
  ASSERT_GT(id, 0) << "no trial logging";
  testing::fill_disk(dir.path() / "disk" / "filler", 0);
  ASSERT_TRUE(wait_until([&] { return testing::trial_of(server.port, id)["status"] == "failed"; }, 15s))
      << testing::trial_of(server.port, id).dump() << server.log_text();
  const Json trial = testing::trial_of(server.port, id);
  EXPECT_NE(trial["end_reason"].get<std::string>().find("cannot be written"), std::string::npos) << trial.dump();
  EXPECT_EQ(http_json(server.port, "GET", "/api/health").body["storage"]["state"], "error");
  EXPECT_EQ(http_json(server.port, "POST", "/api/trials", R"({"name":"refused","estimator":"integral"})").status, 503);
  expect_alive_and_in_control(server.port);

  std::filesystem::remove(dir.path() / "disk" / "filler");
  // The end (status, metrics, reason) reaches the database once it can be written.
  ASSERT_TRUE(wait_until([&] { return !testing::trial_of(server.port, id).contains("stored"); }, 15s))
      << testing::trial_of(server.port, id).dump();
  EXPECT_TRUE(wait_until([&] { return testing::start_trial(server.port) > id; }, 10s)) << server.log_text();
  EXPECT_EQ(WEXITSTATUS(server.stop()), 0) << server.log_text();
  db::Database check(db);
  const auto stored = check.get_trial(id);
  ASSERT_TRUE(stored);
  EXPECT_EQ(stored->status, db::TrialStatus::kFailed);
  EXPECT_TRUE(stored->metrics_json);
  EXPECT_EQ(check.integrity_check(), "ok");
}

TEST(UnwritableDisk, AnImmutableLogFailsTheTrialAndTheServerStaysUp) {
  const testing::TempDir dir("softarm-fault");
  const auto db = dir.file("trials.db");
  testing::ServeProcess server(db, dir.file("serve.log"), {"--preset", "fma-1", "--time-scale", "5"});
  ASSERT_GT(server.port, 0) << server.log_text();
  const std::int64_t id = testing::start_logged_trial(server.port, 1000);
  ASSERT_GT(id, 0) << "no trial logging";
  testing::Immutable frozen({db, db.string() + "-wal"});
  if (!frozen.applied()) GTEST_SKIP() << "chattr +i needs root and a file system that has it";
  ASSERT_TRUE(wait_until([&] { return testing::trial_of(server.port, id)["status"] == "failed"; }, 15s))
      << testing::trial_of(server.port, id).dump() << server.log_text();
  expect_alive_and_in_control(server.port);
  EXPECT_EQ(http_json(server.port, "POST", "/api/trials", R"({"name":"refused","estimator":"integral"})").status, 503);
  frozen.lift();
  EXPECT_TRUE(wait_until([&] { return !testing::trial_of(server.port, id).contains("stored"); }, 15s));
  EXPECT_TRUE(wait_until([&] { return testing::start_trial(server.port) > id; }, 10s)) << server.log_text();
  EXPECT_EQ(WEXITSTATUS(server.stop()), 0) << server.log_text();
  db::Database check(db);
  EXPECT_EQ(check.get_trial(id)->status, db::TrialStatus::kFailed);
}

TEST(ReadOnlyDatabase, TheServerWarnsServesWhatIsStoredAndRefusesTrials) {
  const testing::TempDir dir("softarm-fault");
  const auto db = dir.file("trials.db");
  {
    testing::ServeProcess first(db, dir.file("first.log"), {"--preset", "fma-1", "--time-scale", "5"});
    ASSERT_GT(first.port, 0) << first.log_text();
    const std::int64_t id =
        testing::start_trial(first.port, R"({"name":"kept","estimator":"integral","duration_s":0.5})");
    ASSERT_GT(id, 0);
    ASSERT_TRUE(wait_until([&] { return testing::trial_of(first.port, id)["status"] == "completed"; }, 10s));
    EXPECT_EQ(WEXITSTATUS(first.stop()), 0);
  }
  testing::Immutable frozen({db});
  if (!frozen.applied()) GTEST_SKIP() << "chattr +i needs root and a file system that has it";
  testing::ServeProcess server(db, dir.file("serve.log"), {"--preset", "fma-1"});
  ASSERT_GT(server.port, 0) << server.log_text();
  EXPECT_NE(server.log_text().find("opened read-only"), std::string::npos) << server.log_text();
  EXPECT_NE(server.log_text().find(db.string()), std::string::npos) << server.log_text();
  EXPECT_EQ(testing::trial_of(server.port, 1)["status"], "completed");
  EXPECT_EQ(http_json(server.port, "GET", "/api/trials/1/samples.csv").status, 200);
  const testing::JsonResponse refused =
      http_json(server.port, "POST", "/api/trials", R"({"name":"no","estimator":"integral"})");
  EXPECT_EQ(refused.status, 503);
  EXPECT_EQ(refused.body["error"]["code"], "read_only");
  EXPECT_EQ(http_json(server.port, "GET", "/api/health").body["storage"]["read_only"], true);
  expect_alive_and_in_control(server.port);
  EXPECT_EQ(WEXITSTATUS(server.stop()), 0) << server.log_text();
}

TEST(NotADatabase, TheServerExitsNamingTheFile) {
  const testing::TempDir dir("softarm-fault");
  const auto db = dir.file("notes.txt");
  {
    std::ofstream text(db);
    text << std::string(8192, 'x');
  }
  testing::ChildProcess server(
      {SOFTARM_BIN, "serve", "--listen", "127.0.0.1:0", "--db", db.string(), "--token", testing::kServeToken},
      dir.file("serve.log"));
  const int status = testing::wait_exit(server, 10s);
  EXPECT_TRUE(status != -1 && WIFEXITED(status) && WEXITSTATUS(status) == 1) << server.log_text();
  EXPECT_NE(server.log_text().find("not a database"), std::string::npos) << server.log_text();
  EXPECT_NE(server.log_text().find(db.string()), std::string::npos) << server.log_text();
}

}  // namespace
}  // namespace softarm
