// Issue 9, item 5: two servers on one database. The second exits with status 1 and a message that
// names the file and the first's PID, before it touches the file: the first's running trial is
// not aborted and loses no sample.
#include <gtest/gtest.h>

#include <sys/wait.h>

#include <chrono>
#include <string>

#include "db/database.hpp"
#include "tests/faults/fault_support.hpp"
#include "tests/temp_dir.hpp"

namespace softarm {
namespace {

using namespace std::chrono_literals;
using testing::Json;
using testing::wait_until;

TEST(TwoServers, TheSecondOnTheSameDatabaseExitsNamingTheFileAndTheHolder) {
  const testing::TempDir dir("softarm-fault");
  const auto db = dir.file("trials.db");
  testing::ServeProcess first(db, dir.file("first.log"), {"--preset", "fma-1", "--time-scale", "5"});
  ASSERT_GT(first.port, 0) << first.log_text();
  const std::int64_t id = testing::start_logged_trial(first.port, 500);
  ASSERT_GT(id, 0) << "no trial logging";

  testing::ChildProcess second({SOFTARM_BIN, "serve", "--listen", "127.0.0.1:0", "--db", db.string(), "--token",
                                testing::kServeToken, "--preset", "fma-1"},
                               dir.file("second.log"));
  const int status = testing::wait_exit(second, 10s);
  ASSERT_NE(status, -1) << "the second server kept running: " << second.log_text();
  ASSERT_TRUE(WIFEXITED(status)) << second.log_text();
  EXPECT_EQ(WEXITSTATUS(status), 1) << second.log_text();
  const std::string message = second.log_text();
  EXPECT_NE(message.find(db.string()), std::string::npos) << message;
  EXPECT_NE(message.find("pid " + std::to_string(first.pid)), std::string::npos) << message;

  // The first never noticed.
  EXPECT_EQ(testing::trial_of(first.port, id)["status"], "running");
  const testing::JsonResponse stopped =
      testing::http_json(first.port, "POST", "/api/trials/" + std::to_string(id) + "/stop");
  ASSERT_EQ(stopped.status, 200) << stopped.body.dump();
  EXPECT_EQ(stopped.body["status"], "stopped");
  EXPECT_EQ(stopped.body["dropped_samples"], 0);
  EXPECT_EQ(WEXITSTATUS(first.stop()), 0);

  // With the first gone, a server starts on the file at once (the lock went with the process).
  testing::ServeProcess third(db, dir.file("third.log"), {"--preset", "fma-1"});
  EXPECT_GT(third.port, 0) << third.log_text();
}

TEST(TwoServers, ALockLeftByAKilledServerDoesNotBlockTheNext) {
  const testing::TempDir dir("softarm-fault");
  const auto db = dir.file("trials.db");
  {
    testing::ServeProcess killed(db, dir.file("killed.log"), {"--preset", "fma-1"});
    ASSERT_GT(killed.port, 0) << killed.log_text();
    killed.kill_hard();
  }
  testing::ServeProcess next(db, dir.file("next.log"), {"--preset", "fma-1"});
  EXPECT_GT(next.port, 0) << next.log_text();
}

}  // namespace
}  // namespace softarm
