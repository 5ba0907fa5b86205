// The trial log on real SQLite files in a temporary folder: schema and migrations, crash
// recovery, trials and events, and the exports parsed back.
#include "db/database.hpp"

#include <gtest/gtest.h>
#include <sqlite3.h>
#include <unistd.h>

#include <charconv>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>
#include <sstream>
#include <streambuf>
#include <string>
#include <vector>

#include "db/sample_columns.hpp"
#include "tests/temp_dir.hpp"

namespace softarm::db {
namespace {

namespace fs = std::filesystem;

struct TempDir : testing::TempDir {
  TempDir() : testing::TempDir("softarm-db") {}
};

// Plain SQLite access to look at a file behind the Database's back.
class Raw {
 public:
  explicit Raw(const fs::path& path) {
    if (sqlite3_open(path.c_str(), &db_) != SQLITE_OK) throw std::runtime_error("open failed");
  }
  ~Raw() { sqlite3_close(db_); }
  void exec(const std::string& sql) {
    char* message = nullptr;
    const int rc = sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &message);
    const std::string text = message != nullptr ? message : "";
    sqlite3_free(message);
    if (rc != SQLITE_OK) throw std::runtime_error(sql + ": " + text);
  }
  // Every value of the first column of the query, as text ("NULL" for NULL).
  std::vector<std::string> column(const std::string& sql) {
    sqlite3_stmt* stmt = nullptr;
    if (sqlite3_prepare_v2(db_, sql.c_str(), -1, &stmt, nullptr) != SQLITE_OK) {
      throw std::runtime_error(sql + ": " + sqlite3_errmsg(db_));
    }
    std::vector<std::string> out;
    while (sqlite3_step(stmt) == SQLITE_ROW) {
      const auto* text = reinterpret_cast<const char*>(sqlite3_column_text(stmt, 0));
      out.emplace_back(text != nullptr ? text : "NULL");
    }
    sqlite3_finalize(stmt);
    return out;
  }
  std::string value(const std::string& sql) {
    const std::vector<std::string> values = column(sql);
    return values.empty() ? std::string("<none>") : values.front();
  }

 private:
  sqlite3* db_ = nullptr;
};

// Awkward on purpose: values without a short decimal form, tiny and huge, a NaN.
control::Sample make_sample(std::int64_t seq, int fmas, bool true_tip) {
  control::Sample s;
  const double k = static_cast<double>(seq);
  s.seq = seq;
  s.t_s = 0.001 * k + 1.0 / 3.0;
  s.mode = seq % 3 == 0 ? control::Mode::kRunning : seq % 3 == 1 ? control::Mode::kEstop : control::Mode::kFault;
  s.estimator = seq % 2 == 0 ? control::EstimatorKind::kIntegral : control::EstimatorKind::kRbfnn;
  s.tip_m = {std::sin(k) / 7.0, 1e-300 * (k + 1.0), -2.0 / 3.0};
  s.target_m = {0.5, std::numeric_limits<double>::max(), -0.0};
  s.fmas = fmas;
  for (int j = 0; j < fmas; ++j) {
    auto& e = s.fma[static_cast<std::size_t>(j)];
    auto& c = s.command[static_cast<std::size_t>(j)];
    const double b = 10.0 * (j + 1) + k;
    e.theta_rad = b + std::sqrt(2.0);
    e.phi_rad = b + std::sqrt(3.0);
    e.theta_hat_rad = b + std::acos(-1.0);
    e.phi_hat_rad = seq == 5 ? std::numeric_limits<double>::quiet_NaN() : b + std::exp(1.0);
    c.u = b + 1e-17;
    e.delta_hat = -b / 3.0;
    c.pressure_kpa = {b + 0.1, b + 0.2, b + 0.3};
  }
  s.has_true_tip = true_tip;
  if (true_tip) s.true_tip_m = {k * 1e-3, 0.1 + k, -1.0 / 9.0};
  return s;
}

std::vector<control::Sample> make_samples(std::int64_t n, int fmas, bool true_tip) {
  std::vector<control::Sample> out;
  for (std::int64_t i = 0; i < n; ++i) out.push_back(make_sample(i, fmas, true_tip));
  return out;
}

// Equal as stored: exactly, NaN equals NaN. SQLite keeps a REAL without fraction as an integer on
// disk, so -0.0 reads back as 0.0 (which == accepts).
bool same(double a, double b) { return (std::isnan(a) && std::isnan(b)) || a == b; }

void expect_same(const control::Sample& got, const control::Sample& want, int fmas, bool true_tip) {
  EXPECT_EQ(got.seq, want.seq);
  EXPECT_TRUE(same(got.t_s, want.t_s)) << want.seq;
  EXPECT_EQ(got.mode, want.mode);
  EXPECT_EQ(got.estimator, want.estimator);
  for (int i = 0; i < 3; ++i) {
    EXPECT_TRUE(same(got.tip_m[i], want.tip_m[i])) << want.seq << " tip " << i;
    EXPECT_TRUE(same(got.target_m[i], want.target_m[i])) << want.seq << " target " << i;
  }
  EXPECT_EQ(got.fmas, fmas);
  for (std::size_t j = 0; j < static_cast<std::size_t>(fmas); ++j) {
    const auto &g = got.fma[j], &w = want.fma[j];
    EXPECT_TRUE(same(g.theta_rad, w.theta_rad));
    EXPECT_TRUE(same(g.phi_rad, w.phi_rad));
    EXPECT_TRUE(same(g.theta_hat_rad, w.theta_hat_rad));
    EXPECT_TRUE(same(g.phi_hat_rad, w.phi_hat_rad)) << want.seq;
    EXPECT_TRUE(same(got.command[j].u, want.command[j].u));
    EXPECT_TRUE(same(g.delta_hat, w.delta_hat));
    for (std::size_t k = 0; k < 3; ++k)
      EXPECT_TRUE(same(got.command[j].pressure_kpa[k], want.command[j].pressure_kpa[k]));
  }
  EXPECT_EQ(got.has_true_tip, true_tip && want.has_true_tip);
  if (true_tip) {
    for (int i = 0; i < 3; ++i) EXPECT_TRUE(same(got.true_tip_m[i], want.true_tip_m[i]));
  }
}

TrialInfo trial_info(const char* name, int fmas = 1, bool true_tip = true) {
  TrialInfo info;
  info.name = name;
  info.preset = fmas == 2 ? "fma-2" : "fma-1";
  info.plant = "sim";
  info.estimator = control::EstimatorKind::kRbfnn;
  info.fmas = fmas;
  info.true_tip = true_tip;
  info.config_json = R"({"gains":{"kp":0.2,"kI":10}})";
  return info;
}

std::vector<std::string> split(const std::string& line) {
  std::vector<std::string> out;
  std::string field;
  std::istringstream in(line);
  while (std::getline(in, field, ',')) out.push_back(field);
  if (!line.empty() && line.back() == ',') out.emplace_back();
  return out;
}

double parse_double(const std::string& field) {
  if (field.empty()) return std::numeric_limits<double>::quiet_NaN();
  double v = 0.0;
  const auto r = std::from_chars(field.data(), field.data() + field.size(), v);
  EXPECT_EQ(r.ec, std::errc{}) << field;
  EXPECT_EQ(r.ptr, field.data() + field.size()) << field;
  return v;
}

class DatabaseTest : public ::testing::Test {
 protected:
  TempDir dir_;
  fs::path path_ = dir_.file("trials.db");
};

TEST_F(DatabaseTest, NewFileGetsTheSchemaInWalMode) {
  {
    Database db(path_);
    EXPECT_EQ(db.schema_version(), Database::kSchemaVersion);
    EXPECT_EQ(db.migrations_applied(), Database::kSchemaVersion);
    EXPECT_EQ(db.recovered_trials(), 0);
    EXPECT_EQ(db.integrity_check(), "ok");
  }
  Raw raw(path_);
  EXPECT_EQ(raw.value("PRAGMA journal_mode"), "wal");
  EXPECT_EQ(raw.value("PRAGMA user_version"), "4");
  EXPECT_EQ(raw.value("PRAGMA page_size"), "32768");
  EXPECT_EQ(raw.column("SELECT name FROM sqlite_schema WHERE type = 'table' ORDER BY name"),
            (std::vector<std::string>{"events", "samples", "trial_blobs", "trials"}));
  // One column per SPEC §6 sample column for two FMAs and the true tip, after the key.
  std::vector<std::string> want = {"trial_id"};
  for (const std::string& c : sample_columns(2, true)) want.push_back(c);
  EXPECT_EQ(raw.column("SELECT name FROM pragma_table_info('samples') ORDER BY cid"), want);
  EXPECT_NE(raw.value("SELECT sql FROM sqlite_schema WHERE name = 'samples'").find("WITHOUT ROWID"), std::string::npos);
  EXPECT_EQ(raw.column("SELECT name FROM pragma_table_info('trials') ORDER BY cid"),
            (std::vector<std::string>{"id", "name", "status", "started_at", "ended_at", "preset", "plant", "estimator",
                                      "fmas", "true_tip", "config_json", "metrics_json", "dropped_samples",
                                      "end_reason", "stored_samples"}));
  EXPECT_EQ(raw.column("SELECT name FROM pragma_table_info('events') ORDER BY cid"),
            (std::vector<std::string>{"id", "trial_id", "t_s", "wall_time", "kind", "payload_json"}));
}

TEST_F(DatabaseTest, ReopeningDoesNotMigrateAgain) {
  std::int64_t id = 0;
  {
    Database db(path_);
    id = db.create_trial(trial_info("first"));
    db.finish_trial(id, TrialStatus::kCompleted, "{}", 0);
  }
  Database db(path_);
  EXPECT_EQ(db.migrations_applied(), 0);
  EXPECT_EQ(db.schema_version(), Database::kSchemaVersion);
  ASSERT_TRUE(db.get_trial(id));
  EXPECT_EQ(db.get_trial(id)->name, "first");
}

TEST_F(DatabaseTest, MigratesAHandMadeVersionZeroFile) {
  {
    Raw raw(path_);
    raw.exec("CREATE TABLE notes (text TEXT); INSERT INTO notes VALUES ('keep me');");
    ASSERT_EQ(raw.value("PRAGMA user_version"), "0");
  }
  Database db(path_);
  EXPECT_EQ(db.migrations_applied(), Database::kSchemaVersion);
  EXPECT_EQ(db.schema_version(), Database::kSchemaVersion);
  const std::int64_t id = db.create_trial(trial_info("after migration"));
  EXPECT_EQ(db.get_trial(id)->status, TrialStatus::kRunning);
  Raw raw(path_);
  EXPECT_EQ(raw.value("SELECT text FROM notes"), "keep me");
  EXPECT_EQ(raw.value("PRAGMA journal_mode"), "wal");
}

TEST_F(DatabaseTest, RefusesASchemaNewerThanItKnows) {
  { Raw(path_).exec("PRAGMA user_version = 99"); }
  EXPECT_THROW(Database db(path_), DbError);
}

TEST_F(DatabaseTest, RefusesAFileThatIsNotADatabase) {
  {
    std::ofstream junk(path_);
    junk << "this is not an SQLite file, it only has a long enough header to be looked at......\n";
  }
  EXPECT_THROW(Database db(path_), DbError);
}

TEST_F(DatabaseTest, TrialRunsFromCreateToFinish) {
  Database db(path_);
  const std::int64_t id = db.create_trial(trial_info("step", 2, false));
  const TrialRecord running = *db.get_trial(id);
  EXPECT_EQ(running.status, TrialStatus::kRunning);
  EXPECT_EQ(running.name, "step");
  EXPECT_EQ(running.preset, "fma-2");
  EXPECT_EQ(running.plant, "sim");
  EXPECT_EQ(running.estimator, control::EstimatorKind::kRbfnn);
  EXPECT_EQ(running.fmas, 2);
  EXPECT_FALSE(running.true_tip);
  EXPECT_EQ(nlohmann::json::parse(running.config_json)["gains"]["kI"], 10);
  EXPECT_FALSE(running.ended_at);
  EXPECT_FALSE(running.metrics_json);
  // ISO-8601 UTC with milliseconds.
  ASSERT_EQ(running.started_at.size(), 24u) << running.started_at;
  EXPECT_EQ(running.started_at[10], 'T');
  EXPECT_EQ(running.started_at.back(), 'Z');

  EXPECT_THROW(db.finish_trial(id, TrialStatus::kRunning, "{}", 0), std::invalid_argument);
  EXPECT_TRUE(db.finish_trial(id, TrialStatus::kStopped, R"({"samples":3,"dropped_samples":2})", 2));
  EXPECT_FALSE(db.finish_trial(id, TrialStatus::kCompleted, "{}", 0)) << "already finished";
  EXPECT_FALSE(db.finish_trial(id + 100, TrialStatus::kCompleted, "{}", 0));
  const TrialRecord done = *db.get_trial(id);
  EXPECT_EQ(done.status, TrialStatus::kStopped);
  ASSERT_TRUE(done.ended_at);
  EXPECT_GE(*done.ended_at, done.started_at);
  EXPECT_EQ(nlohmann::json::parse(*done.metrics_json)["samples"], 3);
  EXPECT_EQ(done.dropped_samples, 2);

  const nlohmann::json j = nlohmann::json::parse(to_json(done));
  EXPECT_EQ(j["id"], id);
  EXPECT_EQ(j["status"], "stopped");
  EXPECT_EQ(j["config"]["gains"]["kp"], 0.2);
  EXPECT_EQ(j["metrics"]["dropped_samples"], 2);
  EXPECT_EQ(j["dropped_samples"], 2);

  const std::int64_t second = db.create_trial(trial_info("second"));
  const std::vector<TrialRecord> all = db.list_trials();
  ASSERT_EQ(all.size(), 2u);
  EXPECT_EQ(all[0].id, id);
  EXPECT_EQ(all[1].id, second);
  EXPECT_FALSE(db.get_trial(12345));
}

TEST_F(DatabaseTest, RefusesBadTrialData) {
  Database db(path_);
  TrialInfo bad_json = trial_info("bad");
  bad_json.config_json = "{not json";
  EXPECT_THROW(db.create_trial(bad_json), DbError);
  TrialInfo bad_fmas = trial_info("bad");
  bad_fmas.fmas = 3;
  EXPECT_THROW(db.create_trial(bad_fmas), std::invalid_argument);
  const std::int64_t id = db.create_trial(trial_info("ok"));
  try {
    db.finish_trial(id, TrialStatus::kCompleted, "{oops", 0);
    ADD_FAILURE() << "invalid metrics JSON was stored";
  } catch (const DbError& e) {
    EXPECT_TRUE(e.is_constraint()) << e.what();
  }
  EXPECT_EQ(db.get_trial(id)->status, TrialStatus::kRunning);
}

TEST_F(DatabaseTest, CrashRecoveryAbortsRunningTrialsAndKeepsTheirSamples) {
  std::int64_t crashed = 0, finished = 0;
  {
    Database db(path_);
    finished = db.create_trial(trial_info("finished"));
    db.insert_samples(finished, make_samples(10, 1, true));
    db.finish_trial(finished, TrialStatus::kCompleted, "{}", 0);
    crashed = db.create_trial(trial_info("crashed"));
    db.insert_samples(crashed, make_samples(250, 1, true));
    db.add_event(crashed, "trial_started", R"({"by":"test"})", 0.0);
    // Closed without finish_trial, as a killed process would leave it.
  }
  {
    // A second connection to a live log must not abort its trials.
    Database observer(path_, DatabaseOptions{.recover_running = false});
    EXPECT_EQ(observer.recovered_trials(), 0);
    EXPECT_EQ(observer.get_trial(crashed)->status, TrialStatus::kRunning);
  }
  Database db(path_);
  EXPECT_EQ(db.recovered_trials(), 1);
  const TrialRecord t = *db.get_trial(crashed);
  EXPECT_EQ(t.status, TrialStatus::kAborted);
  EXPECT_TRUE(t.ended_at);
  EXPECT_EQ(db.sample_count(crashed), 250);
  EXPECT_EQ(db.get_trial(finished)->status, TrialStatus::kCompleted);
  EXPECT_EQ(db.integrity_check(), "ok");
  const std::vector<EventRecord> events = db.list_events(crashed);
  ASSERT_EQ(events.size(), 2u);
  EXPECT_EQ(events[1].kind, "trial_aborted");
  EXPECT_EQ(nlohmann::json::parse(events[1].payload_json)["samples"], 250);
  std::int64_t expected = 0;
  db.for_each_sample(crashed, [&](const control::Sample& s) { EXPECT_EQ(s.seq, expected++); });
  EXPECT_EQ(expected, 250);

  Database again(path_);
  EXPECT_EQ(again.recovered_trials(), 0) << "an aborted trial stays aborted";
}

TEST_F(DatabaseTest, SamplesRoundTripThroughForEachSample) {
  Database db(path_);
  for (const int fmas : {1, 2}) {
    for (const bool true_tip : {false, true}) {
      const std::int64_t id = db.create_trial(trial_info("roundtrip", fmas, true_tip));
      const std::vector<control::Sample> samples = make_samples(40, fmas, true_tip);
      db.insert_samples(id, samples);
      EXPECT_EQ(db.sample_count(id), 40);
      std::size_t i = 0;
      const std::int64_t n = db.for_each_sample(id, [&](const control::Sample& s) {
        ASSERT_LT(i, samples.size());
        expect_same(s, samples[i++], fmas, true_tip);
      });
      EXPECT_EQ(n, 40);
    }
  }
  // A 1-FMA trial stores NULL in the FMA 2 columns, a trial without a true tip NULL there.
  Raw raw(path_);
  EXPECT_EQ(raw.value("SELECT count(*) FROM samples WHERE trial_id = 1 AND theta2_rad IS NULL AND "
                      "p23_kpa IS NULL AND true_tip_x_m IS NULL"),
            "40");
  EXPECT_EQ(raw.value("SELECT count(*) FROM samples WHERE trial_id = 4 AND theta2_rad IS NOT NULL"), "40");
}

TEST_F(DatabaseTest, TrialBlobsAreKeptByNameAndGoWithTheTrial) {
  Database db(path_);
  const std::int64_t id = db.create_trial(trial_info("blobs"));
  const std::vector<std::uint8_t> data = {0, 1, 2, 255, 0, 7};
  EXPECT_FALSE(db.trial_blob(id, "plot"));
  EXPECT_TRUE(db.put_trial_blob(id, "plot", data));
  EXPECT_EQ(db.trial_blob(id, "plot"), data);  // NUL bytes included
  EXPECT_TRUE(db.put_trial_blob(id, "plot", std::vector<std::uint8_t>{9}));
  EXPECT_EQ(db.trial_blob(id, "plot"), std::vector<std::uint8_t>{9});
  EXPECT_FALSE(db.put_trial_blob(id + 50, "plot", data));
  EXPECT_TRUE(db.delete_trial(id));
  Raw raw(path_);
  EXPECT_EQ(raw.value("SELECT count(*) FROM trial_blobs"), "0");
}

TEST_F(DatabaseTest, AVersionOneFileIsMigratedToTwoWithItsTrials) {
  {
    Database db(path_);
    db.create_trial(trial_info("before"));
  }
  {
    Raw raw(path_);
    raw.exec("DROP TABLE trial_blobs; PRAGMA user_version = 1;");
  }
  Database db(path_);
  EXPECT_EQ(db.migrations_applied(), 3);
  EXPECT_EQ(db.schema_version(), 4);
  EXPECT_EQ(db.list_trials().size(), 1u);
  EXPECT_TRUE(db.put_trial_blob(1, "plot", std::vector<std::uint8_t>{1, 2}));
}

// Version 3 rebuilds the trials table (for the 'failed' status): what references it (events and
// blobs, ON DELETE CASCADE) must survive the rebuild, and the new status and reason be taken.
TEST_F(DatabaseTest, AVersionTwoFileIsMigratedToThreeKeepingEventsSamplesAndBlobs) {
  {
    Database db(path_);
    const std::int64_t id = db.create_trial(trial_info("before"));
    db.insert_samples(id, make_samples(10, 1, false));
    db.add_event(id, "estop", "{}", 1.5);
    db.put_trial_blob(id, "plot", std::vector<std::uint8_t>{1, 2, 3});
    db.finish_trial(id, TrialStatus::kStopped, "{}", 0);
    db.create_trial(trial_info("running when the old server died"));
  }
  {
    // The version 2 table, as that schema made it.
    Raw raw(path_);
    raw.exec(
        "PRAGMA foreign_keys = OFF; CREATE TABLE trials_v2 AS SELECT id, name, status, started_at, ended_at, "
        "preset, plant, estimator, fmas, true_tip, config_json, metrics_json, dropped_samples FROM trials; "
        "DROP TABLE trials; ALTER TABLE trials_v2 RENAME TO trials; PRAGMA user_version = 2;");
  }
  Database db(path_);
  EXPECT_EQ(db.migrations_applied(), 2);
  EXPECT_EQ(db.schema_version(), 4);
  EXPECT_EQ(db.integrity_check(), "ok");
  ASSERT_EQ(db.list_trials().size(), 2u);
  EXPECT_EQ(db.list_trials()[0].status, TrialStatus::kStopped);
  EXPECT_EQ(db.list_trials()[1].status, TrialStatus::kAborted);  // recovered after the migration
  EXPECT_EQ(db.sample_count(1), 10);
  EXPECT_EQ(db.trial_blob(1, "plot"), (std::vector<std::uint8_t>{1, 2, 3}));
  const std::vector<EventRecord> events = db.list_events(1);
  ASSERT_EQ(events.size(), 1u);
  EXPECT_EQ(events[0].kind, "estop");
  const std::int64_t failed = db.create_trial(trial_info("disk full"));
  EXPECT_TRUE(db.finish_trial(failed, TrialStatus::kFailed, "{}", 3, "disk full"));
  EXPECT_EQ(db.get_trial(failed)->status, TrialStatus::kFailed);
  EXPECT_EQ(db.get_trial(failed)->end_reason, "disk full");
  EXPECT_FALSE(db.get_trial(1)->end_reason);
  // Foreign keys are on again: deleting a trial still takes its events and blobs.
  EXPECT_TRUE(db.delete_trial(1));
  Raw raw(path_);
  EXPECT_EQ(raw.value("SELECT count(*) FROM trial_blobs"), "0");
  EXPECT_EQ(raw.value("SELECT count(*) FROM events WHERE trial_id = 1"), "0");
}

// Version 4 widens the estimator CHECK (issue 11): a version 3 file keeps its trials, their
// reasons and sample counts, and takes trials and samples of the new estimators, read back by name.
TEST_F(DatabaseTest, AVersionThreeFileIsMigratedToFourAndTakesTheNewEstimators) {
  {
    Database db(path_);
    const std::int64_t id = db.create_trial(trial_info("before"));
    db.insert_samples(id, make_samples(10, 1, false));
    db.add_event(id, "estop", "{}", 1.5);
    db.finish_trial(id, TrialStatus::kFailed, "{}", 0, "disk full");
  }
  {
    // The version 3 table, as that schema made it (its CHECK knows two estimators).
    Raw raw(path_);
    raw.exec(
        "PRAGMA foreign_keys = OFF; CREATE TABLE trials_v3 (id INTEGER PRIMARY KEY, name TEXT NOT NULL, "
        "status TEXT NOT NULL DEFAULT 'running', started_at TEXT NOT NULL, ended_at TEXT, preset TEXT NOT NULL, "
        "plant TEXT NOT NULL, estimator TEXT NOT NULL CHECK (estimator IN ('integral', 'rbfnn')), "
        "fmas INTEGER NOT NULL, true_tip INTEGER NOT NULL DEFAULT 0, config_json TEXT NOT NULL DEFAULT '{}', "
        "metrics_json TEXT, dropped_samples INTEGER NOT NULL DEFAULT 0, end_reason TEXT, stored_samples INTEGER); "
        "INSERT INTO trials_v3 SELECT * FROM trials; DROP TABLE trials; ALTER TABLE trials_v3 RENAME TO trials; "
        "PRAGMA user_version = 3;");
  }
  Database db(path_);
  EXPECT_EQ(db.migrations_applied(), 1);
  EXPECT_EQ(db.schema_version(), 4);
  EXPECT_EQ(db.integrity_check(), "ok");
  ASSERT_EQ(db.list_trials().size(), 1u);
  EXPECT_EQ(db.get_trial(1)->status, TrialStatus::kFailed);
  EXPECT_EQ(db.get_trial(1)->end_reason, "disk full");
  EXPECT_EQ(db.get_trial(1)->estimator, control::EstimatorKind::kRbfnn);
  EXPECT_EQ(db.sample_count(1), 10);
  EXPECT_EQ(db.list_events(1).size(), 1u);
  for (const control::EstimatorKind kind :
       {control::EstimatorKind::kRbfnnResidual, control::EstimatorKind::kRbfnnJoint}) {
    TrialInfo info = trial_info(control::to_string(kind));
    info.estimator = kind;
    const std::int64_t id = db.create_trial(info);
    std::vector<control::Sample> samples = make_samples(3, 1, false);
    for (control::Sample& s : samples) s.estimator = kind;
    db.insert_samples(id, samples);
    db.finish_trial(id, TrialStatus::kCompleted, "{}", 0);
    EXPECT_EQ(db.get_trial(id)->estimator, kind);
    int read = 0;
    db.for_each_sample(id, [&](const control::Sample& back) {
      EXPECT_EQ(back.estimator, kind);
      ++read;
    });
    EXPECT_EQ(read, 3);
  }
}

TEST_F(DatabaseTest, TrialsComeInPagesOfTheNewest) {
  Database db(path_);
  for (int i = 0; i < 7; ++i) db.create_trial(trial_info(std::to_string(i).c_str()));
  EXPECT_EQ(db.trial_count(), 7);
  auto ids = [](const std::vector<TrialRecord>& trials) {
    std::vector<std::int64_t> out;
    for (const TrialRecord& t : trials) out.push_back(t.id);
    return out;
  };
  EXPECT_EQ(ids(db.list_trials(3)), (std::vector<std::int64_t>{5, 6, 7}));
  EXPECT_EQ(ids(db.list_trials(3, 5)), (std::vector<std::int64_t>{2, 3, 4}));
  EXPECT_EQ(ids(db.list_trials(3, 2)), (std::vector<std::int64_t>{1}));
  EXPECT_TRUE(db.list_trials(3, 1).empty());
  EXPECT_EQ(ids(db.list_trials(100)).size(), 7u);
  EXPECT_THROW(db.list_trials(0), std::invalid_argument);
}

TEST_F(DatabaseTest, OpenErrorsNameTheFile) {
  {
    std::ofstream garbage(path_);
    garbage << std::string(4096, 'x');
  }
  try {
    Database db(path_);
    FAIL() << "opened a file that is not a database";
  } catch (const DbError& e) {
    EXPECT_NE(std::string(e.what()).find(path_.string()), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("not a database"), std::string::npos) << e.what();
  }
}

TEST_F(DatabaseTest, AReadOnlyFileOpensReadOnlyAndSaysSo) {
  {
    Database db(path_);
    db.create_trial(trial_info("kept"));
    EXPECT_FALSE(db.read_only());
  }
  // Immutable (chattr +i) binds root too; without root, the permission bits do.
  const bool immutable =
      ::geteuid() == 0 && std::system(("chattr +i '" + path_.string() + "' 2>/dev/null").c_str()) == 0;
  if (!immutable) std::filesystem::permissions(path_, std::filesystem::perms::owner_read);
  struct Restore {
    std::filesystem::path path;
    bool immutable;
    ~Restore() {
      if (immutable) (void)!std::system(("chattr -i '" + path.string() + "'").c_str());
      std::filesystem::permissions(path, std::filesystem::perms::owner_all);
    }
  } restore{path_, immutable};
  if (!immutable && ::geteuid() == 0) GTEST_SKIP() << "root without chattr writes any file";
  Database db(path_);
  EXPECT_TRUE(db.read_only());
  ASSERT_EQ(db.list_trials().size(), 1u);
  EXPECT_EQ(db.list_trials()[0].status, TrialStatus::kRunning);  // no crash recovery on a read-only file
  EXPECT_THROW(db.create_trial(trial_info("refused")), DbError);
}

TEST_F(DatabaseTest, TimeRangeIsTheFirstAndLastSampleBySeq) {
  Database db(path_);
  const std::int64_t id = db.create_trial(trial_info("range"));
  EXPECT_FALSE(db.time_range(id));
  EXPECT_FALSE(db.time_range(id + 100));
  // inserted out of order: the ends are by seq, not by insertion
  std::vector<control::Sample> samples = make_samples(300, 1, true);
  db.insert_samples(id, std::vector<control::Sample>(samples.begin() + 100, samples.end()));
  db.insert_samples(id, std::vector<control::Sample>(samples.begin(), samples.begin() + 100));
  const auto range = db.time_range(id);
  ASSERT_TRUE(range);
  EXPECT_EQ(range->first, samples.front().t_s);
  EXPECT_EQ(range->second, samples.back().t_s);
}

TEST_F(DatabaseTest, InsertSamplesIsOneTransaction) {
  Database db(path_);
  const std::int64_t id = db.create_trial(trial_info("dup"));
  std::vector<control::Sample> samples = make_samples(20, 1, true);
  samples[15].seq = 3;  // duplicate key: the whole call is refused
  try {
    db.insert_samples(id, samples);
    ADD_FAILURE() << "a duplicate seq was stored";
  } catch (const DbError& e) {
    EXPECT_TRUE(e.is_constraint()) << e.what();
  }
  EXPECT_EQ(db.sample_count(id), 0);
  try {
    db.insert_samples(id + 7, make_samples(2, 1, true));
    ADD_FAILURE() << "samples of an unknown trial were stored";
  } catch (const DbError& e) {
    EXPECT_TRUE(e.is_constraint()) << e.what();
  }
  // Inside the caller's transaction, insert_samples joins it.
  {
    Database::Transaction txn(db);
    db.insert_samples(id, make_samples(5, 1, true));
    db.add_event(id, "note");
  }  // rolled back
  EXPECT_EQ(db.sample_count(id), 0);
  EXPECT_TRUE(db.list_events(id).empty());
  {
    Database::Transaction txn(db);
    db.insert_samples(id, make_samples(5, 1, true));
    db.add_event(id, "note");
    txn.commit();
  }
  EXPECT_EQ(db.sample_count(id), 5);
  // A refusal inside the caller's transaction rolls all of it back.
  {
    Database::Transaction txn(db);
    db.add_event(id, "lost with the transaction");
    EXPECT_THROW(db.insert_samples(id, make_samples(5, 1, true)), DbError);  // seq 0..4 exist
    EXPECT_THROW(txn.commit(), DbError);
  }
  EXPECT_EQ(db.sample_count(id), 5);
  EXPECT_EQ(db.list_events(id).size(), 1u);
  db.insert_samples(id, std::vector<control::Sample>(samples.begin() + 5, samples.begin() + 10));
  EXPECT_EQ(db.sample_count(id), 10);
}

TEST_F(DatabaseTest, CsvExportHasTheSpecHeaderAndEverySample) {
  Database db(path_);
  for (const int fmas : {1, 2}) {
    for (const bool true_tip : {false, true}) {
      const std::int64_t id = db.create_trial(trial_info("csv", fmas, true_tip));
      const std::vector<control::Sample> samples = make_samples(300, fmas, true_tip);
      db.insert_samples(id, samples);
      std::ostringstream out;
      ASSERT_TRUE(db.export_csv(id, out));
      std::istringstream in(out.str());
      std::string line;
      ASSERT_TRUE(std::getline(in, line));
      const std::vector<std::string> columns = sample_columns(fmas, true_tip);
      EXPECT_EQ(split(line), columns);
      std::size_t row = 0;
      while (std::getline(in, line)) {
        ASSERT_LT(row, samples.size());
        const control::Sample& want = samples[row];
        const std::vector<std::string> f = split(line);
        ASSERT_EQ(f.size(), columns.size()) << line;
        control::Sample got;
        got.seq = std::stoll(f[0]);
        got.t_s = parse_double(f[1]);
        got.mode = *parse_mode(f[2]);
        got.estimator = *parse_estimator(f[3]);
        for (int i = 0; i < 3; ++i) {
          got.tip_m[i] = parse_double(f[4 + static_cast<std::size_t>(i)]);
          got.target_m[i] = parse_double(f[7 + static_cast<std::size_t>(i)]);
        }
        got.fmas = fmas;
        for (std::size_t j = 0; j < static_cast<std::size_t>(fmas); ++j) {
          const std::size_t c = 10 + 9 * j;
          got.fma[j].theta_rad = parse_double(f[c]);
          got.fma[j].phi_rad = parse_double(f[c + 1]);
          got.fma[j].theta_hat_rad = parse_double(f[c + 2]);
          got.fma[j].phi_hat_rad = parse_double(f[c + 3]);
          got.command[j].u = parse_double(f[c + 4]);
          got.fma[j].delta_hat = parse_double(f[c + 5]);
          for (std::size_t k = 0; k < 3; ++k) got.command[j].pressure_kpa[k] = parse_double(f[c + 6 + k]);
        }
        if (true_tip) {
          const std::size_t c = 10 + 9 * static_cast<std::size_t>(fmas);
          got.has_true_tip = !f[c].empty();
          for (int i = 0; i < 3; ++i) got.true_tip_m[i] = parse_double(f[c + static_cast<std::size_t>(i)]);
        }
        expect_same(got, want, fmas, true_tip);
        ++row;
      }
      EXPECT_EQ(row, samples.size());
    }
  }
  std::ostringstream none;
  EXPECT_FALSE(db.export_csv(999, none));
  const std::int64_t empty = db.create_trial(trial_info("empty", 1, false));
  std::ostringstream header_only;
  ASSERT_TRUE(db.export_csv(empty, header_only));
  EXPECT_EQ(header_only.str(),
            "seq,t_s,mode,estimator,tip_x_m,tip_y_m,tip_z_m,target_x_m,target_y_m,target_z_m,"
            "theta1_rad,phi1_rad,theta_hat1_rad,phi_hat1_rad,u1,delta_hat1,p11_kpa,p12_kpa,p13_kpa\n");
  std::ostringstream empty_json;
  ASSERT_TRUE(db.export_json(empty, empty_json));
  EXPECT_TRUE(nlohmann::json::parse(empty_json.str())["samples"].empty());
}

TEST_F(DatabaseTest, JsonExportParsesAndHasEverySample) {
  Database db(path_);
  const std::int64_t id = db.create_trial(trial_info("json", 2, true));
  const std::vector<control::Sample> samples = make_samples(1200, 2, true);
  db.insert_samples(id, samples);
  db.finish_trial(id, TrialStatus::kCompleted, R"({"samples":1200})", 0);
  std::ostringstream out;
  ASSERT_TRUE(db.export_json(id, out));
  const nlohmann::json j = nlohmann::json::parse(out.str());
  EXPECT_EQ(j["trial"]["id"], id);
  EXPECT_EQ(j["trial"]["status"], "completed");
  EXPECT_EQ(j["trial"]["metrics"]["samples"], 1200);
  const std::vector<std::string> columns = sample_columns(2, true);
  EXPECT_EQ(j["columns"].get<std::vector<std::string>>(), columns);
  ASSERT_EQ(j["samples"].size(), samples.size());
  for (std::size_t r = 0; r < samples.size(); ++r) {
    const nlohmann::json& row = j["samples"][r];
    const control::Sample& s = samples[r];
    ASSERT_EQ(row.size(), columns.size());
    EXPECT_EQ(row[0], s.seq);
    EXPECT_TRUE(same(row[1].get<double>(), s.t_s));
    EXPECT_EQ(row[2], control::to_string(s.mode));
    EXPECT_EQ(row[3], control::to_string(s.estimator));
    EXPECT_TRUE(same(row[4].get<double>(), s.tip_m.x()));
    EXPECT_TRUE(same(row[8].get<double>(), s.target_m.y()));
    EXPECT_TRUE(same(row[10].get<double>(), s.fma[0].theta_rad));
    // NaN (phi_hat1 of seq 5) is null.
    if (s.seq == 5) {
      EXPECT_TRUE(row[13].is_null());
    } else {
      EXPECT_TRUE(same(row[13].get<double>(), s.fma[0].phi_hat_rad));
    }
    EXPECT_TRUE(same(row[27].get<double>(), s.command[1].pressure_kpa[2]));
    EXPECT_TRUE(same(row[30].get<double>(), s.true_tip_m.z()));
  }
}

// A stream that fails once it has taken `limit` bytes: a client gone mid-download.
class FailingBuffer : public std::streambuf {
 public:
  explicit FailingBuffer(std::streamsize limit) : left_(limit) {}

 protected:
  std::streamsize xsputn(const char*, std::streamsize n) override {
    if (n > left_) return 0;
    left_ -= n;
    return n;
  }
  int_type overflow(int_type c) override { return xsputn(nullptr, 1) == 1 ? c : traits_type::eof(); }

 private:
  std::streamsize left_;
};

TEST_F(DatabaseTest, ExportsStopWhenTheStreamFails) {
  Database db(path_);
  const std::int64_t id = db.create_trial(trial_info("big", 2, true));
  db.insert_samples(id, make_samples(20000, 2, true));
  FailingBuffer csv_buffer(100000);
  std::ostream csv(&csv_buffer);
  EXPECT_THROW(db.export_csv(id, csv), std::ios_base::failure);
  FailingBuffer json_buffer(100000);
  std::ostream json(&json_buffer);
  EXPECT_THROW(db.export_json(id, json), std::ios_base::failure);
  // The connection is still usable.
  EXPECT_EQ(db.sample_count(id), 20000);
}

TEST_F(DatabaseTest, DeleteRemovesTheTrialItsSamplesAndEvents) {
  Database db(path_);
  const std::int64_t gone = db.create_trial(trial_info("gone"));
  const std::int64_t kept = db.create_trial(trial_info("kept"));
  db.insert_samples(gone, make_samples(100, 1, true));
  db.insert_samples(kept, make_samples(30, 1, true));
  db.add_event(gone, "estop", R"({"reason":"button"})", 1.5);
  db.add_event(kept, "trial_started");
  db.add_event(std::nullopt, "server_started");

  EXPECT_TRUE(db.delete_trial(gone));
  EXPECT_FALSE(db.delete_trial(gone));
  EXPECT_FALSE(db.get_trial(gone));
  EXPECT_EQ(db.sample_count(gone), 0);
  EXPECT_TRUE(db.list_events(gone).empty());
  EXPECT_EQ(db.sample_count(kept), 30);
  EXPECT_EQ(db.list_events(kept).size(), 1u);
  const std::vector<EventRecord> all = db.list_events();
  ASSERT_EQ(all.size(), 2u);
  EXPECT_FALSE(all[1].trial_id);
  EXPECT_EQ(all[1].kind, "server_started");
  Raw raw(path_);
  EXPECT_EQ(raw.value("SELECT count(*) FROM samples"), "30");
  EXPECT_EQ(db.integrity_check(), "ok");
}

TEST_F(DatabaseTest, EventsKeepTheirFields) {
  Database db(path_);
  const std::int64_t id = db.create_trial(trial_info("events"));
  db.add_event(id, "estimator", R"({"from":"integral","to":"rbfnn"})", 12.25);
  EXPECT_THROW(db.add_event(id, "bad", "{nope"), DbError);
  const std::vector<EventRecord> events = db.list_events(id);
  ASSERT_EQ(events.size(), 1u);
  EXPECT_EQ(events[0].trial_id, id);
  EXPECT_EQ(events[0].t_s, 12.25);
  EXPECT_EQ(events[0].kind, "estimator");
  EXPECT_EQ(nlohmann::json::parse(events[0].payload_json)["to"], "rbfnn");
  EXPECT_EQ(events[0].wall_time.back(), 'Z');
}

}  // namespace
}  // namespace softarm::db
