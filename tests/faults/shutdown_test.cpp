// Issue 9, item 4: SIGTERM or SIGINT during a trial. A clean shutdown ends the trial as 'stopped'
// with its metrics and dropped count, stores it, then exits 0; the next start has nothing to
// abort.
#include <gtest/gtest.h>

#include <signal.h>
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

class Shutdown : public ::testing::TestWithParam<int> {};

TEST_P(Shutdown, EndsTheRunningTrialStoppedWithItsMetricsThenExits) {
  const int signal = GetParam();
  const testing::TempDir dir("softarm-fault");
  const auto db = dir.file("trials.db");
  std::int64_t id = 0;
  std::int64_t before = 0;
  {
    testing::ServeProcess server(db, dir.file("serve.log"), {"--preset", "fma-1", "--time-scale", "5"});
    ASSERT_GT(server.port, 0) << server.log_text();
    id = testing::start_trial(server.port);
    ASSERT_GT(id, 0);
    ASSERT_TRUE(wait_until([&] { return (before = testing::stored_samples(server.port, id)) > 1000; }, 20s));
    ::kill(server.pid, signal);
    const int status = testing::wait_exit(server, 20s);
    ASSERT_NE(status, -1) << "still running 20 s after the signal: " << server.log_text();
    ASSERT_TRUE(WIFEXITED(status)) << server.log_text();
    EXPECT_EQ(WEXITSTATUS(status), 0) << server.log_text();
  }
  db::Database check(db, db::DatabaseOptions{false, 5000});
  const auto trial = check.get_trial(id);
  ASSERT_TRUE(trial);
  EXPECT_EQ(trial->status, db::TrialStatus::kStopped);
  ASSERT_TRUE(trial->metrics_json);
  const Json metrics = Json::parse(*trial->metrics_json);
  // Every sample the loop made is counted, and every one of them is stored.
  EXPECT_GE(metrics["samples"].get<std::int64_t>(), before);
  EXPECT_EQ(metrics["samples"].get<std::int64_t>(), check.sample_count(id) + trial->dropped_samples);
  EXPECT_EQ(metrics["dropped_samples"].get<std::int64_t>(), trial->dropped_samples);
  EXPECT_GT(metrics["sim_time_s"].get<double>(), 1.0);
  bool stopped_event = false;
  for (const db::EventRecord& e : check.list_events(id)) stopped_event |= e.kind == "trial_stopped";
  EXPECT_TRUE(stopped_event);
  // A restart finds nothing left running.
  db::Database reopened(db);
  EXPECT_EQ(reopened.recovered_trials(), 0);
}

// A closed terminal (SIGHUP) or a reader of its output that went away (SIGPIPE) must not end the
// process that controls the arm: it keeps running the trial, and SIGTERM still stops it cleanly.
TEST(Signals, HangupAndBrokenPipeDoNotEndTheServer) {
  const testing::TempDir dir("softarm-fault");
  testing::ServeProcess server(dir.file("trials.db"), dir.file("serve.log"),
                               {"--preset", "fma-1", "--time-scale", "5"});
  ASSERT_GT(server.port, 0) << server.log_text();
  const std::int64_t id = testing::start_trial(server.port);
  ASSERT_GT(id, 0);
  for (const int signal : {SIGHUP, SIGPIPE}) {
    ::kill(server.pid, signal);
    const std::int64_t before = testing::stored_samples(server.port, id);
    EXPECT_TRUE(wait_until([&] { return testing::stored_samples(server.port, id) > before + 500; }, 10s))
        << "signal " << signal << ": " << server.log_text();
  }
  EXPECT_EQ(testing::trial_of(server.port, id)["status"], "running");
  const int status = server.stop();
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << server.log_text();
}

INSTANTIATE_TEST_SUITE_P(Signals, Shutdown, ::testing::Values(SIGTERM, SIGINT),
                         [](const ::testing::TestParamInfo<int>& signal) {
                           return signal.param == SIGTERM ? "Sigterm" : "Sigint";
                         });

}  // namespace
}  // namespace softarm
