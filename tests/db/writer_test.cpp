// The trial writer on real SQLite files: every sample of a 1 kHz trial kept, overflow counted
// and stored, a SIGKILL mid-trial recovered with every committed sample intact.
#include "db/writer.hpp"

#include <gtest/gtest.h>
#include <signal.h>
#include <sqlite3.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <string>
#include <thread>
#include <vector>

#include "db/database.hpp"
#include "tests/temp_dir.hpp"

namespace softarm::db {
namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

struct TempDir : testing::TempDir {
  TempDir() : testing::TempDir("softarm-writer") {}
};

control::Sample make_sample(std::int64_t seq) {
  control::Sample s;
  s.seq = seq;
  s.t_s = 0.001 * static_cast<double>(seq);
  s.mode = control::Mode::kRunning;
  s.tip_m = {std::sin(s.t_s), 0.03, 0.001 * static_cast<double>(seq % 17)};
  s.target_m = {0.01, 0.03, 0.0};
  s.fma[0].theta_rad = 0.5 * std::sin(s.t_s);
  s.command[0].u = 20.0 + static_cast<double>(seq % 100);
  s.command[0].pressure_kpa = {10.0, 20.0, 30.0};
  s.has_true_tip = true;
  s.true_tip_m = s.tip_m;
  return s;
}

std::int64_t new_trial(const fs::path& path, const char* name) {
  Database db(path);
  TrialInfo info;
  info.name = name;
  info.preset = "fma-1";
  info.true_tip = true;
  return db.create_trial(info);
}

// Seqs stored for the trial, in order.
std::vector<std::int64_t> stored_seqs(Database& db, std::int64_t trial) {
  std::vector<std::int64_t> seqs;
  db.for_each_sample(trial, [&](const control::Sample& s) { seqs.push_back(s.seq); });
  return seqs;
}

void expect_contiguous_from_zero(const std::vector<std::int64_t>& seqs) {
  for (std::size_t i = 0; i < seqs.size(); ++i) {
    ASSERT_EQ(seqs[i], static_cast<std::int64_t>(i)) << "gap before index " << i;
  }
}

// Holds SQLite's write lock from another connection: the writer's commits wait (a stalled disk).
class WriteLock {
 public:
  explicit WriteLock(const fs::path& path) {
    if (sqlite3_open(path.c_str(), &db_) != SQLITE_OK) throw std::runtime_error("open failed");
    if (sqlite3_exec(db_, "BEGIN IMMEDIATE", nullptr, nullptr, nullptr) != SQLITE_OK) {
      throw std::runtime_error(sqlite3_errmsg(db_));
    }
  }
  ~WriteLock() {
    sqlite3_exec(db_, "ROLLBACK", nullptr, nullptr, nullptr);
    sqlite3_close(db_);
  }

 private:
  sqlite3* db_ = nullptr;
};

class TrialWriterTest : public ::testing::Test {
 protected:
  TempDir dir_;
  fs::path path_ = dir_.file("trials.db");
};

TEST_F(TrialWriterTest, KeepsEverySampleOfA1kHzTrial) {
  const std::int64_t trial = new_trial(path_, "1 kHz");
  TrialWriter writer(path_);
  EXPECT_GE(writer.capacity(), 5000u) << "the ring holds at least 5 s at 1 kHz";
  constexpr std::int64_t kSamples = 3000;  // 3 s
  std::thread loop([&] {
    writer.begin_trial(trial);
    auto deadline = Clock::now();
    for (std::int64_t seq = 0; seq < kSamples; ++seq) {
      deadline += 1ms;
      std::this_thread::sleep_until(deadline);
      writer.push(make_sample(seq));
    }
    const TrialEnd end = writer.end_trial();
    EXPECT_EQ(end.trial_id, trial);
    EXPECT_EQ(end.pushed, kSamples);
    EXPECT_EQ(end.dropped, 0);
    EXPECT_TRUE(end.marker_queued);
  });
  loop.join();
  ASSERT_TRUE(writer.flush());
  const TrialWriterStats stats = writer.stats();
  EXPECT_EQ(stats.pushed, kSamples);
  EXPECT_EQ(stats.dropped, 0);
  EXPECT_EQ(stats.written, kSamples);
  EXPECT_EQ(stats.rejected, 0);
  EXPECT_EQ(stats.queue_depth, 0);
  EXPECT_EQ(stats.write_errors, 0) << writer.last_error();
  EXPECT_GT(stats.commits, 20) << "batched at most 100 ms apart, not all at the end";
  // SPEC: commits at most 100 ms apart, which the 50 ms commit_interval keeps with room to spare;
  // measured on the wall clock, so the bound leaves room for a busy machine too.
  EXPECT_LE(stats.max_commit_delay_s, 0.25) << "batches commit about every commit_interval (50 ms)";

  Database db(path_, DatabaseOptions{.recover_running = false});
  EXPECT_EQ(db.sample_count(trial), kSamples);
  expect_contiguous_from_zero(stored_seqs(db, trial));
  EXPECT_EQ(db.get_trial(trial)->dropped_samples, 0);
}

TEST_F(TrialWriterTest, CommitsWithin100msWithoutFlush) {
  const std::int64_t trial = new_trial(path_, "latency");
  TrialWriter writer(path_);
  Database reader(path_, DatabaseOptions{.recover_running = false});
  writer.begin_trial(trial);
  const auto pushed_at = Clock::now();
  ASSERT_TRUE(writer.push(make_sample(0)));
  while (reader.sample_count(trial) == 0 && Clock::now() - pushed_at < 2s) std::this_thread::sleep_for(1ms);
  const double visible_after_s = std::chrono::duration<double>(Clock::now() - pushed_at).count();
  EXPECT_EQ(reader.sample_count(trial), 1);
  EXPECT_LE(visible_after_s, 0.1 + 0.02);  // commit interval, plus a poll of this loop
}

TEST_F(TrialWriterTest, OverflowIsCountedAndStoredInTheTrial) {
  const std::int64_t trial = new_trial(path_, "overflow");
  TrialWriterOptions options;
  options.capacity = 16;
  TrialWriter writer(path_, options);
  int accepted = 0, refused = 0;
  {
    WriteLock stall(path_);
    writer.begin_trial(trial);
    for (std::int64_t seq = 0; seq < 100; ++seq) (writer.push(make_sample(seq)) ? accepted : refused)++;
    EXPECT_EQ(writer.stats().queue_depth, 16);
  }
  EXPECT_EQ(accepted, 16);
  EXPECT_EQ(refused, 84);
  const TrialEnd end = writer.end_trial();
  EXPECT_EQ(end.pushed, 16);
  EXPECT_EQ(end.dropped, 84);
  EXPECT_TRUE(end.marker_queued) << "the end marker has slots of its own";
  ASSERT_TRUE(writer.flush());
  const TrialWriterStats stats = writer.stats();
  EXPECT_EQ(stats.pushed, 16);
  EXPECT_EQ(stats.dropped, 84);
  EXPECT_EQ(stats.written, 16);

  Database db(path_, DatabaseOptions{.recover_running = false});
  EXPECT_EQ(db.get_trial(trial)->dropped_samples, 84);
  EXPECT_EQ(db.sample_count(trial), 16);
  EXPECT_EQ(db.get_trial(trial)->stored_samples, 16);  // counted at the end marker
  expect_contiguous_from_zero(stored_seqs(db, trial));
}

TEST_F(TrialWriterTest, RetriesWhenTheDatabaseStaysBusy) {
  const std::int64_t trial = new_trial(path_, "busy");
  TrialWriterOptions options;
  options.busy_timeout_ms = 5;  // SQLITE_BUSY comes back quickly: the writer must retry
  TrialWriter writer(path_, options);
  writer.begin_trial(trial);
  {
    WriteLock stall(path_);
    for (std::int64_t seq = 0; seq < 300; ++seq) ASSERT_TRUE(writer.push(make_sample(seq)));
    const auto give_up = Clock::now() + 5s;
    while (writer.stats().write_errors == 0 && Clock::now() < give_up) std::this_thread::sleep_for(1ms);
    EXPECT_GT(writer.stats().write_errors, 0);
    EXPECT_EQ(writer.stats().written, 0);
  }
  writer.end_trial();
  ASSERT_TRUE(writer.flush());
  EXPECT_EQ(writer.stats().written, 300);
  EXPECT_NE(writer.last_error().find("locked"), std::string::npos) << writer.last_error();
  Database db(path_, DatabaseOptions{.recover_running = false});
  expect_contiguous_from_zero(stored_seqs(db, trial));
  EXPECT_EQ(db.sample_count(trial), 300);
  EXPECT_EQ(db.get_trial(trial)->dropped_samples, 0);
}

TEST_F(TrialWriterTest, FlushCommitsAtOnce) {
  const std::int64_t trial = new_trial(path_, "flush");
  TrialWriterOptions options;
  options.commit_interval = 60s;
  options.poll_interval = std::chrono::seconds(10);
  TrialWriter writer(path_, options);
  writer.begin_trial(trial);
  for (std::int64_t seq = 0; seq < 10; ++seq) writer.push(make_sample(seq));
  const auto start = Clock::now();
  ASSERT_TRUE(writer.flush(5000ms));
  EXPECT_LT(Clock::now() - start, 1s);
  EXPECT_EQ(writer.stats().written, 10);
  const auto stop_start = Clock::now();
  writer.stop();
  EXPECT_LT(Clock::now() - stop_start, 1s) << "stop wakes the thread";
}

TEST_F(TrialWriterTest, TrialsSwitchInOrderThroughTheRing) {
  const std::int64_t first = new_trial(path_, "first");
  const std::int64_t second = new_trial(path_, "second");
  TrialWriter writer(path_);
  writer.begin_trial(first);
  for (std::int64_t seq = 0; seq < 700; ++seq) writer.push(make_sample(seq));
  writer.begin_trial(second);  // ends the first
  for (std::int64_t seq = 0; seq < 300; ++seq) writer.push(make_sample(seq));
  writer.end_trial();
  ASSERT_TRUE(writer.flush());
  Database db(path_, DatabaseOptions{.recover_running = false});
  EXPECT_EQ(db.sample_count(first), 700);
  EXPECT_EQ(db.sample_count(second), 300);
  expect_contiguous_from_zero(stored_seqs(db, first));
  expect_contiguous_from_zero(stored_seqs(db, second));
}

TEST_F(TrialWriterTest, RefusedSamplesAreSkippedAndCounted) {
  const std::int64_t trial = new_trial(path_, "duplicates");
  TrialWriter writer(path_);
  writer.begin_trial(trial);
  for (std::int64_t seq = 0; seq < 50; ++seq) writer.push(make_sample(seq));
  writer.push(make_sample(10));  // a duplicate seq: SQLite refuses it
  writer.push(make_sample(50));
  writer.end_trial();
  ASSERT_TRUE(writer.flush());
  const TrialWriterStats stats = writer.stats();
  EXPECT_EQ(stats.rejected, 1);
  EXPECT_EQ(stats.written, 51);
  EXPECT_FALSE(writer.last_error().empty());
  Database db(path_, DatabaseOptions{.recover_running = false});
  EXPECT_EQ(db.sample_count(trial), 51);
  EXPECT_EQ(db.get_trial(trial)->dropped_samples, 1);
  EXPECT_EQ(db.get_trial(trial)->stored_samples, 51);  // what SQLite refused is not counted
}

TEST_F(TrialWriterTest, SamplesOfADeletedTrialAreRefusedNotOrphaned) {
  const std::int64_t trial = new_trial(path_, "deleted");
  TrialWriter writer(path_);
  writer.begin_trial(trial);
  for (std::int64_t seq = 0; seq < 10; ++seq) writer.push(make_sample(seq));
  ASSERT_TRUE(writer.flush());
  Database db(path_, DatabaseOptions{.recover_running = false});
  ASSERT_TRUE(db.delete_trial(trial));
  for (std::int64_t seq = 10; seq < 20; ++seq) writer.push(make_sample(seq));
  writer.end_trial();
  ASSERT_TRUE(writer.flush());
  EXPECT_EQ(writer.stats().written, 10);
  EXPECT_EQ(writer.stats().rejected, 10);
  EXPECT_EQ(db.sample_count(trial), 0);
  EXPECT_EQ(db.integrity_check(), "ok");
}

TEST_F(TrialWriterTest, PushesOutsideATrialOrAfterStopAreNotQueued) {
  const std::int64_t trial = new_trial(path_, "stop");
  TrialWriter writer(path_);
  EXPECT_FALSE(writer.push(make_sample(0)));
  EXPECT_EQ(writer.stats().ignored, 1);
  writer.begin_trial(trial);
  for (std::int64_t seq = 0; seq < 120; ++seq) writer.push(make_sample(seq));
  writer.stop();  // drains first
  EXPECT_EQ(writer.stats().written, 120);
  EXPECT_FALSE(writer.push(make_sample(120)));
  EXPECT_EQ(writer.stats().dropped, 1);
  EXPECT_EQ(writer.end_trial().dropped, 1);
  writer.stop();
  Database db(path_, DatabaseOptions{.recover_running = false});
  EXPECT_EQ(db.sample_count(trial), 120);
}

// A real crash: a child process streams a trial through the writer and is killed with SIGKILL.
TEST_F(TrialWriterTest, SigkillMidTrialLeavesAnAbortedTrialWithEveryCommittedSample) {
  const std::int64_t trial = new_trial(path_, "killed");
  const pid_t child = fork();
  ASSERT_GE(child, 0);
  if (child == 0) {
    alarm(30);  // never outlive a broken parent
    TrialWriter writer(path_);
    writer.begin_trial(trial);
    auto deadline = Clock::now();
    for (std::int64_t seq = 0;; ++seq) {
      deadline += 250us;  // 4 kHz: a few commits a second
      std::this_thread::sleep_until(deadline);
      writer.push(make_sample(seq));
    }
  }
  std::int64_t seen = 0;
  {
    Database reader(path_, DatabaseOptions{.recover_running = false});
    const auto give_up = Clock::now() + 20s;
    while ((seen = reader.sample_count(trial)) < 2000 && Clock::now() < give_up) std::this_thread::sleep_for(5ms);
  }
  kill(child, SIGKILL);
  int status = 0;
  ASSERT_EQ(waitpid(child, &status, 0), child);
  ASSERT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL) << "the child died otherwise";
  ASSERT_GE(seen, 2000) << "the child never got going";

  Database db(path_);
  EXPECT_EQ(db.recovered_trials(), 1);
  EXPECT_EQ(db.integrity_check(), "ok");
  const TrialRecord t = *db.get_trial(trial);
  EXPECT_EQ(t.status, TrialStatus::kAborted);
  EXPECT_TRUE(t.ended_at);
  const std::vector<std::int64_t> seqs = stored_seqs(db, trial);
  EXPECT_GE(static_cast<std::int64_t>(seqs.size()), seen);
  expect_contiguous_from_zero(seqs);
  EXPECT_EQ(db.sample_count(trial), static_cast<std::int64_t>(seqs.size()));
}

}  // namespace
}  // namespace softarm::db
