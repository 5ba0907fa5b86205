#include "db/database.hpp"

#include <sqlite3.h>

#include <array>
#include <charconv>
#include <cmath>
#include <condition_variable>
#include <exception>
#include <ios>
#include <limits>
#include <mutex>
#include <nlohmann/json.hpp>
#include <thread>
#include <utility>

#include "db/sample_columns.hpp"

namespace softarm::db {
namespace {

// The samples table holds exactly two FMA column groups.
static_assert(control::kMaxFmas == 2, "schema v1 stores the columns of two FMAs");

constexpr const char* kNow = "strftime('%Y-%m-%dT%H:%M:%fZ','now')";

// Schema steps, applied in order; step i takes user_version from i to i + 1. A released step is
// never edited: a change of schema is a new step.
const char* const kMigrations[] = {
    // 1: trials, samples (one column per SPEC §6 sample column, two FMAs, true tip), events.
    R"sql(
CREATE TABLE trials (
  id INTEGER PRIMARY KEY,
  name TEXT NOT NULL,
  status TEXT NOT NULL DEFAULT 'running'
    CHECK (status IN ('running', 'completed', 'stopped', 'aborted', 'estop', 'fault')),
  started_at TEXT NOT NULL,
  ended_at TEXT,
  preset TEXT NOT NULL,
  plant TEXT NOT NULL,
  estimator TEXT NOT NULL CHECK (estimator IN ('integral', 'rbfnn')),
  fmas INTEGER NOT NULL CHECK (fmas BETWEEN 1 AND 2),
  true_tip INTEGER NOT NULL DEFAULT 0 CHECK (true_tip IN (0, 1)),
  config_json TEXT NOT NULL DEFAULT '{}' CHECK (json_valid(config_json)),
  metrics_json TEXT CHECK (metrics_json IS NULL OR json_valid(metrics_json)),
  dropped_samples INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX trials_by_status ON trials (status);
CREATE TABLE samples (
  trial_id INTEGER NOT NULL,
  seq INTEGER NOT NULL,
  t_s REAL,
  mode TEXT NOT NULL,
  estimator TEXT NOT NULL,
  tip_x_m REAL, tip_y_m REAL, tip_z_m REAL,
  target_x_m REAL, target_y_m REAL, target_z_m REAL,
  theta1_rad REAL, phi1_rad REAL, theta_hat1_rad REAL, phi_hat1_rad REAL,
  u1 REAL, delta_hat1 REAL, p11_kpa REAL, p12_kpa REAL, p13_kpa REAL,
  theta2_rad REAL, phi2_rad REAL, theta_hat2_rad REAL, phi_hat2_rad REAL,
  u2 REAL, delta_hat2 REAL, p21_kpa REAL, p22_kpa REAL, p23_kpa REAL,
  true_tip_x_m REAL, true_tip_y_m REAL, true_tip_z_m REAL,
  PRIMARY KEY (trial_id, seq)
) WITHOUT ROWID;
CREATE TABLE events (
  id INTEGER PRIMARY KEY,
  trial_id INTEGER REFERENCES trials (id) ON DELETE CASCADE,
  t_s REAL,
  wall_time TEXT NOT NULL,
  kind TEXT NOT NULL,
  payload_json TEXT NOT NULL DEFAULT '{}' CHECK (json_valid(payload_json))
);
CREATE INDEX events_by_trial ON events (trial_id);
)sql",
    // 2: derived data kept with a trial (e.g. the decimated plot of a long trial), by name.
    R"sql(
CREATE TABLE trial_blobs (
  trial_id INTEGER NOT NULL REFERENCES trials (id) ON DELETE CASCADE,
  name TEXT NOT NULL,
  data BLOB NOT NULL,
  PRIMARY KEY (trial_id, name)
) WITHOUT ROWID;
)sql",
    // 3: status 'failed' (the server could not keep logging the trial: disk full or failing),
    // end_reason, why a trial ended as it did (NULL when it says nothing more than its status),
    // and stored_samples, the count the writer committed, set at the trial's end (NULL before:
    // count the rows), so asking for a finished trial costs no scan of its samples. SQLite cannot change a CHECK in
    // place: the table is rebuilt (foreign keys off
    // around it, see Impl::migrate, so the cascades of events and trial_blobs do not fire).
    R"sql(
CREATE TABLE trials_v3 (
  id INTEGER PRIMARY KEY,
  name TEXT NOT NULL,
  status TEXT NOT NULL DEFAULT 'running'
    CHECK (status IN ('running', 'completed', 'stopped', 'aborted', 'estop', 'fault', 'failed')),
  started_at TEXT NOT NULL,
  ended_at TEXT,
  preset TEXT NOT NULL,
  plant TEXT NOT NULL,
  estimator TEXT NOT NULL CHECK (estimator IN ('integral', 'rbfnn')),
  fmas INTEGER NOT NULL CHECK (fmas BETWEEN 1 AND 2),
  true_tip INTEGER NOT NULL DEFAULT 0 CHECK (true_tip IN (0, 1)),
  config_json TEXT NOT NULL DEFAULT '{}' CHECK (json_valid(config_json)),
  metrics_json TEXT CHECK (metrics_json IS NULL OR json_valid(metrics_json)),
  dropped_samples INTEGER NOT NULL DEFAULT 0,
  end_reason TEXT,
  stored_samples INTEGER
);
INSERT INTO trials_v3 (id, name, status, started_at, ended_at, preset, plant, estimator, fmas, true_tip,
                       config_json, metrics_json, dropped_samples)
  SELECT id, name, status, started_at, ended_at, preset, plant, estimator, fmas, true_tip, config_json,
         metrics_json, dropped_samples FROM trials;
DROP TABLE trials;
ALTER TABLE trials_v3 RENAME TO trials;
CREATE INDEX trials_by_status ON trials (status);
)sql",
    // 4: the estimators 'rbfnn-residual' and 'rbfnn-joint' (issue 11); the table is rebuilt as in
    // step 3 to widen the CHECK. Samples keep their estimator as text without a CHECK.
    R"sql(
CREATE TABLE trials_v4 (
  id INTEGER PRIMARY KEY,
  name TEXT NOT NULL,
  status TEXT NOT NULL DEFAULT 'running'
    CHECK (status IN ('running', 'completed', 'stopped', 'aborted', 'estop', 'fault', 'failed')),
  started_at TEXT NOT NULL,
  ended_at TEXT,
  preset TEXT NOT NULL,
  plant TEXT NOT NULL,
  estimator TEXT NOT NULL CHECK (estimator IN ('integral', 'rbfnn', 'rbfnn-residual', 'rbfnn-joint')),
  fmas INTEGER NOT NULL CHECK (fmas BETWEEN 1 AND 2),
  true_tip INTEGER NOT NULL DEFAULT 0 CHECK (true_tip IN (0, 1)),
  config_json TEXT NOT NULL DEFAULT '{}' CHECK (json_valid(config_json)),
  metrics_json TEXT CHECK (metrics_json IS NULL OR json_valid(metrics_json)),
  dropped_samples INTEGER NOT NULL DEFAULT 0,
  end_reason TEXT,
  stored_samples INTEGER
);
INSERT INTO trials_v4 (id, name, status, started_at, ended_at, preset, plant, estimator, fmas, true_tip,
                       config_json, metrics_json, dropped_samples, end_reason, stored_samples)
  SELECT id, name, status, started_at, ended_at, preset, plant, estimator, fmas, true_tip, config_json,
         metrics_json, dropped_samples, end_reason, stored_samples FROM trials;
DROP TABLE trials;
ALTER TABLE trials_v4 RENAME TO trials;
CREATE INDEX trials_by_status ON trials (status);
)sql",
};
// Steps that rebuild a table others reference: run with foreign keys off (a no-op inside a
// transaction, so it is set around it), then checked.
constexpr bool kRebuildsTable[] = {false, false, true, true};
static_assert(std::size(kRebuildsTable) == std::size(kMigrations));
static_assert(std::size(kMigrations) == Database::kSchemaVersion);

// Sample columns as stored, after trial_id (db::sample_columns(2, true), in order).
constexpr int kSampleColumns = 10 + 9 * control::kMaxFmas + 3;
constexpr int kFmaColumn0 = 10;                                       // theta1_rad
constexpr int kTrueTipColumn0 = kFmaColumn0 + 9 * control::kMaxFmas;  // true_tip_x_m

constexpr const char* kSampleSelect =
    "SELECT seq, t_s, mode, estimator, tip_x_m, tip_y_m, tip_z_m, target_x_m, target_y_m, "
    "target_z_m, theta1_rad, phi1_rad, theta_hat1_rad, phi_hat1_rad, u1, delta_hat1, p11_kpa, "
    "p12_kpa, p13_kpa, theta2_rad, phi2_rad, theta_hat2_rad, phi_hat2_rad, u2, delta_hat2, "
    "p21_kpa, p22_kpa, p23_kpa, true_tip_x_m, true_tip_y_m, true_tip_z_m FROM samples "
    "WHERE trial_id = ?1 ORDER BY seq";

// INSERT of `rows` samples in one statement: ?1 is the trial id, row r binds
// ?(2 + 31 r) .. ?(32 + 31 r) in column order. Several rows a statement spread SQLite's
// per-statement cost (cursor, halt) over them. OR ROLLBACK (and no foreign key on samples:
// insert_samples checks the trial itself) spares SQLite the statement journal a multi-row
// statement that may fail half-way needs, which with 32 KiB pages cost a third of the insert.
std::string sample_insert_sql(int rows) {
  std::string sql =
      "INSERT OR ROLLBACK INTO samples (trial_id, seq, t_s, mode, estimator, tip_x_m, tip_y_m, tip_z_m, "
      "target_x_m, target_y_m, target_z_m, theta1_rad, phi1_rad, theta_hat1_rad, phi_hat1_rad, "
      "u1, delta_hat1, p11_kpa, p12_kpa, p13_kpa, theta2_rad, phi2_rad, theta_hat2_rad, "
      "phi_hat2_rad, u2, delta_hat2, p21_kpa, p22_kpa, p23_kpa, true_tip_x_m, true_tip_y_m, "
      "true_tip_z_m) VALUES ";
  for (int r = 0; r < rows; ++r) {
    sql += r == 0 ? "(?1" : ",(?1";
    for (int c = 0; c < kSampleColumns; ++c) sql += ",?" + std::to_string(2 + kSampleColumns * r + c);
    sql += ')';
  }
  return sql;
}
constexpr int kRowsPerInsert = 32;

// Binds one sample as row `row` of a sample_insert_sql statement; returns the OR of the codes.
int bind_sample(sqlite3_stmt* stmt, int row, const control::Sample& s) noexcept {
  const int p0 = 2 + kSampleColumns * row;  // parameter of seq
  int rc = sqlite3_bind_int64(stmt, p0, s.seq);
  rc |= sqlite3_bind_double(stmt, p0 + 1, s.t_s);
  rc |= sqlite3_bind_text(stmt, p0 + 2, control::to_string(s.mode), -1, SQLITE_STATIC);
  rc |= sqlite3_bind_text(stmt, p0 + 3, control::to_string(s.estimator), -1, SQLITE_STATIC);
  for (int i = 0; i < 3; ++i) {
    rc |= sqlite3_bind_double(stmt, p0 + 4 + i, s.tip_m[i]);
    rc |= sqlite3_bind_double(stmt, p0 + 7 + i, s.target_m[i]);
  }
  for (int j = 0; j < control::kMaxFmas; ++j) {
    const int p = p0 + kFmaColumn0 + 9 * j;  // parameter of theta{j}_rad
    if (j < s.fmas) {
      const control::FmaEstimate& e = s.fma[static_cast<std::size_t>(j)];
      const control::FmaCommand& c = s.command[static_cast<std::size_t>(j)];
      rc |= sqlite3_bind_double(stmt, p, e.theta_rad);
      rc |= sqlite3_bind_double(stmt, p + 1, e.phi_rad);
      rc |= sqlite3_bind_double(stmt, p + 2, e.theta_hat_rad);
      rc |= sqlite3_bind_double(stmt, p + 3, e.phi_hat_rad);
      rc |= sqlite3_bind_double(stmt, p + 4, c.u);
      rc |= sqlite3_bind_double(stmt, p + 5, e.delta_hat);
      for (int k = 0; k < control::kChambers; ++k) {
        rc |= sqlite3_bind_double(stmt, p + 6 + k, c.pressure_kpa[static_cast<std::size_t>(k)]);
      }
    } else {
      for (int k = 0; k < 9; ++k) rc |= sqlite3_bind_null(stmt, p + k);
    }
  }
  for (int i = 0; i < 3; ++i) {
    const int p = p0 + kTrueTipColumn0 + i;
    rc |= s.has_true_tip ? sqlite3_bind_double(stmt, p, s.true_tip_m[i]) : sqlite3_bind_null(stmt, p);
  }
  return rc;
}

constexpr const char* kTrialColumns =
    "id, name, status, started_at, ended_at, preset, plant, estimator, fmas, true_tip, "
    "config_json, metrics_json, dropped_samples, end_reason, stored_samples";

[[noreturn]] void fail(sqlite3* db, const std::string& what) {
  throw DbError("sqlite: " + what + ": " + sqlite3_errmsg(db), sqlite3_extended_errcode(db));
}

void check(sqlite3* db, int rc, const std::string& what) {
  if (rc != SQLITE_OK) fail(db, what);
}

// One prepared statement, reset (bindings kept) whenever a Use goes out of scope.
class Statement {
 public:
  Statement() = default;
  Statement(sqlite3* db, const std::string& sql) : db_(db) {
    check(db,
          sqlite3_prepare_v3(db, sql.c_str(), static_cast<int>(sql.size() + 1), SQLITE_PREPARE_PERSISTENT, &stmt_,
                             nullptr),
          "prepare " + sql.substr(0, 60));
  }
  Statement(Statement&& other) noexcept
      : db_(std::exchange(other.db_, nullptr)), stmt_(std::exchange(other.stmt_, nullptr)) {}
  Statement& operator=(Statement&& other) noexcept {
    if (this != &other) {
      sqlite3_finalize(stmt_);
      db_ = std::exchange(other.db_, nullptr);
      stmt_ = std::exchange(other.stmt_, nullptr);
    }
    return *this;
  }
  ~Statement() { sqlite3_finalize(stmt_); }

  sqlite3_stmt* get() const noexcept { return stmt_; }
  sqlite3* db() const noexcept { return db_; }

 private:
  sqlite3* db_ = nullptr;
  sqlite3_stmt* stmt_ = nullptr;
};

// Scoped use of a Statement: binds, steps, and resets it on exit.
class Use {
 public:
  explicit Use(Statement& s) noexcept : s_(s.get()), db_(s.db()) {}
  Use(const Use&) = delete;
  Use& operator=(const Use&) = delete;
  ~Use() { sqlite3_reset(s_); }

  Use& bind(int i, std::int64_t v) { return checked(sqlite3_bind_int64(s_, i, v)); }
  Use& bind(int i, int v) { return checked(sqlite3_bind_int(s_, i, v)); }
  Use& bind(int i, double v) { return checked(sqlite3_bind_double(s_, i, v)); }
  Use& bind(int i, std::string_view v) {
    return checked(sqlite3_bind_text(s_, i, v.data(), static_cast<int>(v.size()), SQLITE_TRANSIENT));
  }
  // Static text (e.g. to_string results) is bound without a copy.
  Use& bind_static(int i, const char* v) { return checked(sqlite3_bind_text(s_, i, v, -1, SQLITE_STATIC)); }
  Use& bind_null(int i) { return checked(sqlite3_bind_null(s_, i)); }
  Use& bind_blob(int i, std::span<const std::uint8_t> v) {
    return checked(sqlite3_bind_blob64(s_, i, v.data(), v.size(), SQLITE_TRANSIENT));
  }

  // true: a row is ready; false: done.
  bool step() {
    const int rc = sqlite3_step(s_);
    if (rc == SQLITE_ROW) return true;
    if (rc == SQLITE_DONE) return false;
    fail(db_, "step " + std::string(sqlite3_sql(s_)).substr(0, 60));
  }
  void run() {
    while (step()) {
    }
  }

  std::int64_t int64(int i) const noexcept { return sqlite3_column_int64(s_, i); }
  double real(int i) const noexcept { return sqlite3_column_double(s_, i); }
  bool is_null(int i) const noexcept { return sqlite3_column_type(s_, i) == SQLITE_NULL; }
  std::span<const std::uint8_t> blob(int i) const noexcept {
    const auto* p = static_cast<const std::uint8_t*>(sqlite3_column_blob(s_, i));
    if (p == nullptr) return {};
    return {p, static_cast<std::size_t>(sqlite3_column_bytes(s_, i))};
  }
  std::string_view text(int i) const noexcept {
    const auto* p = reinterpret_cast<const char*>(sqlite3_column_text(s_, i));
    if (p == nullptr) return {};
    return {p, static_cast<std::size_t>(sqlite3_column_bytes(s_, i))};
  }
  // SQLite stores NaN as NULL, so a NULL real reads back as NaN. column_double gives 0.0 for a
  // NULL: only a zero needs the type check.
  double real_or_nan(int i) const noexcept {
    const double v = sqlite3_column_double(s_, i);
    if (v == 0.0 && sqlite3_column_type(s_, i) == SQLITE_NULL) return std::numeric_limits<double>::quiet_NaN();
    return v;
  }

 private:
  Use& checked(int rc) {
    check(db_, rc, "bind");
    return *this;
  }
  sqlite3_stmt* s_;
  sqlite3* db_;
};

void exec(sqlite3* db, const std::string& sql) {
  char* message = nullptr;
  const int rc = sqlite3_exec(db, sql.c_str(), nullptr, nullptr, &message);
  if (rc != SQLITE_OK) {
    const std::string text = message != nullptr ? message : sqlite3_errstr(rc);
    sqlite3_free(message);
    throw DbError("sqlite: " + sql.substr(0, 60) + ": " + text, sqlite3_extended_errcode(db));
  }
}

std::string pragma_text(sqlite3* db, const std::string& pragma) {
  Statement s(db, "PRAGMA " + pragma);
  Use use(s);
  return use.step() ? std::string(use.text(0)) : std::string();
}

int user_version(sqlite3* db) {
  Statement s(db, "PRAGMA user_version");
  Use use(s);
  return use.step() ? static_cast<int>(use.int64(0)) : 0;
}

void check_fmas(int fmas) {
  if (fmas < 1 || fmas > control::kMaxFmas) {
    throw std::invalid_argument("trial: fmas must be 1.." + std::to_string(control::kMaxFmas) + ", got " +
                                std::to_string(fmas));
  }
}

TrialRecord read_trial(const Use& row) {
  TrialRecord t;
  t.id = row.int64(0);
  t.name = row.text(1);
  t.status = parse_trial_status(row.text(2)).value_or(TrialStatus::kAborted);
  t.started_at = row.text(3);
  if (!row.is_null(4)) t.ended_at = std::string(row.text(4));
  t.preset = row.text(5);
  t.plant = row.text(6);
  t.estimator = parse_estimator(row.text(7)).value_or(control::EstimatorKind::kIntegral);
  t.fmas = static_cast<int>(row.int64(8));
  t.true_tip = row.int64(9) != 0;
  t.config_json = row.text(10);
  if (!row.is_null(11)) t.metrics_json = std::string(row.text(11));
  t.dropped_samples = row.int64(12);
  if (!row.is_null(13)) t.end_reason = std::string(row.text(13));
  if (!row.is_null(14)) t.stored_samples = row.int64(14);
  return t;
}

// Fills s from a kSampleSelect row; fmas and true_tip come from the trial.
void read_sample(const Use& row, int fmas, bool true_tip, control::Sample& s) {
  s.seq = row.int64(0);
  s.t_s = row.real_or_nan(1);
  s.mode = parse_mode(row.text(2)).value_or(control::Mode::kIdle);
  s.estimator = parse_estimator(row.text(3)).value_or(control::EstimatorKind::kIntegral);
  for (int i = 0; i < 3; ++i) {
    s.tip_m[i] = row.real_or_nan(4 + i);
    s.target_m[i] = row.real_or_nan(7 + i);
  }
  s.fmas = fmas;
  for (int j = 0; j < fmas; ++j) {
    const int c = kFmaColumn0 + 9 * j;
    control::FmaEstimate& e = s.fma[static_cast<std::size_t>(j)];
    control::FmaCommand& u = s.command[static_cast<std::size_t>(j)];
    e.theta_rad = row.real_or_nan(c);
    e.phi_rad = row.real_or_nan(c + 1);
    e.theta_hat_rad = row.real_or_nan(c + 2);
    e.phi_hat_rad = row.real_or_nan(c + 3);
    u.u = row.real_or_nan(c + 4);
    e.delta_hat = row.real_or_nan(c + 5);
    for (int k = 0; k < control::kChambers; ++k)
      u.pressure_kpa[static_cast<std::size_t>(k)] = row.real_or_nan(c + 6 + k);
  }
  s.has_true_tip = false;
  if (true_tip) {
    for (int i = 0; i < 3; ++i) {
      s.true_tip_m[i] = row.real_or_nan(kTrueTipColumn0 + i);
      if (!std::isnan(s.true_tip_m[i])) s.has_true_tip = true;
    }
  }
}

// Reads a trial's rows on a helper thread while the caller formats them: for an export, SQLite
// and the formatting cost about the same per row, so overlapping them nearly doubles the rate.
// Until the pipe is destroyed the statement (and its connection) belongs to the helper thread,
// which SQLite's multi-thread mode allows: one thread at a time per connection.
class SamplePipe {
 public:
  SamplePipe(Use& rows, int fmas, bool true_tip) : rows_(rows), fmas_(fmas), true_tip_(true_tip) {
    for (Block& b : blocks_) b.samples.resize(kBlockSamples);
    reader_ = std::thread([this] { read(); });
  }
  SamplePipe(const SamplePipe&) = delete;
  SamplePipe& operator=(const SamplePipe&) = delete;
  ~SamplePipe() {
    {
      std::lock_guard lock(mutex_);
      stop_ = true;
    }
    changed_.notify_all();
    reader_.join();
  }

  // The next samples in seq order; empty at the end. Rethrows what the reader threw.
  std::span<const control::Sample> next() {
    std::unique_lock lock(mutex_);
    if (holding_) {
      ++consumed_;
      holding_ = false;
      changed_.notify_all();
    }
    changed_.wait(lock, [this] { return produced_ > consumed_ || done_; });
    if (produced_ > consumed_) {
      holding_ = true;
      const Block& b = blocks_[consumed_ % kBlocks];
      return {b.samples.data(), b.size};
    }
    if (error_) std::rethrow_exception(error_);
    return {};
  }

 private:
  static constexpr std::size_t kBlockSamples = 512;
  static constexpr std::size_t kBlocks = 4;
  struct Block {
    std::vector<control::Sample> samples;
    std::size_t size = 0;
  };

  void read() {
    try {
      for (std::uint64_t block = 0;; ++block) {
        {
          std::unique_lock lock(mutex_);
          changed_.wait(lock, [&] { return stop_ || block - consumed_ < kBlocks; });
          if (stop_) return;
        }
        Block& b = blocks_[block % kBlocks];
        b.size = 0;
        while (b.size < kBlockSamples && rows_.step()) read_sample(rows_, fmas_, true_tip_, b.samples[b.size++]);
        const bool end = b.size < kBlockSamples;
        {
          std::lock_guard lock(mutex_);
          if (b.size > 0) ++produced_;
          done_ = end;
        }
        changed_.notify_all();
        if (end) return;
      }
    } catch (...) {
      {
        std::lock_guard lock(mutex_);
        error_ = std::current_exception();
        done_ = true;
      }
      changed_.notify_all();
    }
  }

  Use& rows_;
  const int fmas_;
  const bool true_tip_;
  std::array<Block, kBlocks> blocks_;
  std::mutex mutex_;
  std::condition_variable changed_;
  std::uint64_t produced_ = 0;  // blocks filled
  std::uint64_t consumed_ = 0;  // blocks handed back by the caller
  bool holding_ = false;        // the caller is formatting block consumed_
  bool done_ = false;
  bool stop_ = false;
  std::exception_ptr error_;
  std::thread reader_;  // last: starts once everything above exists
};

// Buffered JSON text for export_json's rows.
class JsonOut {
 public:
  explicit JsonOut(std::ostream& out) : out_(out) { buffer_.reserve(kChunk + kRowBytes); }
  void put(char c) { buffer_.push_back(c); }
  void put(std::string_view text) { buffer_.append(text); }
  void number(double v) {
    if (!std::isfinite(v)) {
      buffer_.append("null");
      return;
    }
    char tmp[32];
    const auto r = std::to_chars(tmp, tmp + sizeof tmp, v);
    buffer_.append(tmp, r.ptr);
  }
  void number(std::int64_t v) {
    char tmp[24];
    const auto r = std::to_chars(tmp, tmp + sizeof tmp, v);
    buffer_.append(tmp, r.ptr);
  }
  void maybe_write() {
    if (buffer_.size() < kChunk) return;
    write();
    if (!out_) throw std::ios_base::failure("JSON: writing the stream failed");
  }
  void flush() {
    write();
    out_.flush();
    if (!out_) throw std::ios_base::failure("JSON: writing the stream failed");
  }

 private:
  static constexpr std::size_t kChunk = std::size_t{1} << 18;
  static constexpr std::size_t kRowBytes = 2048;
  void write() {
    out_.write(buffer_.data(), static_cast<std::streamsize>(buffer_.size()));
    buffer_.clear();
  }
  std::ostream& out_;
  std::string buffer_;
};

}  // namespace

DbError::DbError(const std::string& what, int code) : std::runtime_error(what), code_(code) {}

bool DbError::is_constraint() const noexcept {
  const int primary = code_ & 0xff;
  return primary == SQLITE_CONSTRAINT || primary == SQLITE_MISMATCH || primary == SQLITE_TOOBIG;
}

bool is_storage_error(int code) noexcept {
  switch (code & 0xff) {
    case SQLITE_FULL:
    case SQLITE_IOERR:
    case SQLITE_READONLY:
    case SQLITE_CANTOPEN:
    case SQLITE_CORRUPT:
    case SQLITE_NOTADB:
    case SQLITE_PERM: return true;
    default: return false;
  }
}

const char* to_string(TrialStatus status) noexcept {
  switch (status) {
    case TrialStatus::kRunning: return "running";
    case TrialStatus::kCompleted: return "completed";
    case TrialStatus::kStopped: return "stopped";
    case TrialStatus::kAborted: return "aborted";
    case TrialStatus::kEstop: return "estop";
    case TrialStatus::kFault: return "fault";
    case TrialStatus::kFailed: return "failed";
  }
  return "aborted";
}

std::optional<TrialStatus> parse_trial_status(std::string_view text) noexcept {
  for (const TrialStatus s : {TrialStatus::kRunning, TrialStatus::kCompleted, TrialStatus::kStopped,
                              TrialStatus::kAborted, TrialStatus::kEstop, TrialStatus::kFault, TrialStatus::kFailed}) {
    if (text == to_string(s)) return s;
  }
  return std::nullopt;
}

std::optional<control::EstimatorKind> parse_estimator(std::string_view text) noexcept {
  return control::estimator_from_string(text);
}

std::optional<control::Mode> parse_mode(std::string_view text) noexcept {
  for (const control::Mode m :
       {control::Mode::kRunning, control::Mode::kIdle, control::Mode::kEstop, control::Mode::kFault}) {
    if (text == control::to_string(m)) return m;
  }
  return std::nullopt;
}

std::string to_json(const TrialRecord& t) {
  const auto embedded = [](const std::string& text) {
    nlohmann::json parsed = nlohmann::json::parse(text, nullptr, false);
    return parsed.is_discarded() ? nlohmann::json(text) : parsed;
  };
  nlohmann::json j = {{"id", t.id},
                      {"name", t.name},
                      {"status", to_string(t.status)},
                      {"started_at", t.started_at},
                      {"ended_at", t.ended_at ? nlohmann::json(*t.ended_at) : nlohmann::json(nullptr)},
                      {"preset", t.preset},
                      {"plant", t.plant},
                      {"estimator", control::to_string(t.estimator)},
                      {"fmas", t.fmas},
                      {"true_tip", t.true_tip},
                      {"config", embedded(t.config_json)},
                      {"metrics", t.metrics_json ? embedded(*t.metrics_json) : nlohmann::json(nullptr)},
                      {"dropped_samples", t.dropped_samples},
                      {"end_reason", t.end_reason ? nlohmann::json(*t.end_reason) : nlohmann::json(nullptr)}};
  return j.dump();
}

// Closes the connection last: it is the first member of Impl.
struct Connection {
  sqlite3* db = nullptr;
  Connection() = default;
  Connection(const Connection&) = delete;
  Connection& operator=(const Connection&) = delete;
  ~Connection() { sqlite3_close_v2(db); }
};

struct Database::Impl {
  Connection connection;
  sqlite3*& db = connection.db;
  int migrations_applied = 0;
  int recovered_trials = 0;

  // Prepared once, used for the life of the connection (finalised before it closes).
  Statement begin, commit, rollback;
  Statement insert_trial, finish_trial, set_dropped, set_end_counts, get_trial, list_trials, list_trials_page,
      count_trials;
  Statement delete_samples, delete_events, delete_trial;
  Statement insert_event, list_events, list_trial_events;
  Statement insert_sample, insert_samples, count_samples, select_samples, trial_exists, time_range;
  Statement put_blob, get_blob, delete_blobs;

  void begin_immediate() { Use(begin).run(); }
  void commit_now() { Use(commit).run(); }
  void rollback_quietly() noexcept {
    if (sqlite3_get_autocommit(db) != 0) return;  // SQLite already rolled back (e.g. on IOERR)
    sqlite3_step(rollback.get());
    sqlite3_reset(rollback.get());
  }

  void migrate();
  void recover();
  void prepare();
};

void Database::Impl::migrate() {
  const int found = user_version(db);
  if (found > kSchemaVersion) {
    throw DbError("sqlite: the database has schema version " + std::to_string(found) + ", newer than this softarm's " +
                      std::to_string(kSchemaVersion),
                  0);
  }
  for (int version = found; version < kSchemaVersion; ++version) {
    const bool rebuild = kRebuildsTable[version];
    if (rebuild) exec(db, "PRAGMA foreign_keys = OFF");
    exec(db, "BEGIN IMMEDIATE");
    try {
      // Another connection may have migrated between our read and our lock.
      if (user_version(db) == version) {
        exec(db, kMigrations[version]);
        if (rebuild) {
          Statement check_keys(db, "PRAGMA foreign_key_check");
          if (Use(check_keys).step())
            throw DbError("sqlite: migration " + std::to_string(version + 1) + " broke a foreign key", 0);
        }
        exec(db, "PRAGMA user_version = " + std::to_string(version + 1));
        ++migrations_applied;
      }
      exec(db, "COMMIT");
    } catch (...) {
      if (sqlite3_get_autocommit(db) == 0) sqlite3_exec(db, "ROLLBACK", nullptr, nullptr, nullptr);
      if (rebuild) sqlite3_exec(db, "PRAGMA foreign_keys = ON", nullptr, nullptr, nullptr);
      throw;
    }
    if (rebuild) exec(db, "PRAGMA foreign_keys = ON");
  }
}

void Database::Impl::recover() {
  begin_immediate();
  try {
    Statement running(db, "SELECT id FROM trials WHERE status = 'running' ORDER BY id");
    std::vector<std::int64_t> ids;
    {
      Use use(running);
      while (use.step()) ids.push_back(use.int64(0));
    }
    Statement abort(db, std::string("UPDATE trials SET status = 'aborted', ended_at = ") + kNow + " WHERE id = ?1");
    for (const std::int64_t id : ids) {
      Use(abort).bind(1, id).run();
      std::int64_t samples = 0;
      {
        Use count(count_samples);
        count.bind(1, id);
        if (count.step()) samples = count.int64(0);
      }
      const std::string payload = nlohmann::json{
          {"reason", "left running by a previous process"},
          {"status", "aborted"},
          {"samples", samples}}.dump();
      Use(insert_event).bind(1, id).bind_null(2).bind(3, std::string_view("trial_aborted")).bind(4, payload).run();
    }
    commit_now();
    recovered_trials = static_cast<int>(ids.size());
  } catch (...) {
    rollback_quietly();
    throw;
  }
}

void Database::Impl::prepare() {
  const auto make = [this](Statement& s, const std::string& sql) { s = Statement(db, sql); };
  make(begin, "BEGIN IMMEDIATE");
  make(commit, "COMMIT");
  make(rollback, "ROLLBACK");
  make(insert_trial, std::string("INSERT INTO trials (name, status, started_at, preset, plant, estimator, "
                                 "fmas, true_tip, config_json) VALUES (?1, 'running', ") +
                         kNow + ", ?2, ?3, ?4, ?5, ?6, ?7)");
  make(finish_trial, std::string("UPDATE trials SET status = ?2, ended_at = ") + kNow +
                         ", metrics_json = ?3, dropped_samples = max(dropped_samples, ?4), end_reason = ?5 "
                         "WHERE id = ?1 AND status = 'running'");
  make(set_dropped, "UPDATE trials SET dropped_samples = ?2 WHERE id = ?1");
  make(set_end_counts, "UPDATE trials SET dropped_samples = ?2, stored_samples = ?3 WHERE id = ?1");
  make(get_trial, std::string("SELECT ") + kTrialColumns + " FROM trials WHERE id = ?1");
  make(list_trials, std::string("SELECT ") + kTrialColumns + " FROM trials ORDER BY id");
  // The newest ?1 below id ?2, by id.
  make(list_trials_page, std::string("SELECT * FROM (SELECT ") + kTrialColumns +
                             " FROM trials WHERE id < ?2 ORDER BY id DESC LIMIT ?1) ORDER BY id");
  make(count_trials, "SELECT count(*) FROM trials");
  make(delete_samples, "DELETE FROM samples WHERE trial_id = ?1");
  make(delete_events, "DELETE FROM events WHERE trial_id = ?1");
  make(delete_trial, "DELETE FROM trials WHERE id = ?1");
  make(insert_event, std::string("INSERT INTO events (trial_id, t_s, wall_time, kind, payload_json) VALUES "
                                 "(?1, ?2, ") +
                         kNow + ", ?3, ?4)");
  make(list_events, "SELECT id, trial_id, t_s, wall_time, kind, payload_json FROM events ORDER BY id");
  make(list_trial_events,
       "SELECT id, trial_id, t_s, wall_time, kind, payload_json FROM events WHERE trial_id = ?1 ORDER BY id");
  make(insert_sample, sample_insert_sql(1));
  // insert_samples (kRowsPerInsert rows, ~3 ms to prepare) is prepared on first use: most
  // connections only read.
  make(count_samples, "SELECT count(*) FROM samples WHERE trial_id = ?1");
  make(trial_exists, "SELECT 1 FROM trials WHERE id = ?1");
  make(put_blob, "INSERT OR REPLACE INTO trial_blobs (trial_id, name, data) VALUES (?1, ?2, ?3)");
  make(get_blob, "SELECT data FROM trial_blobs WHERE trial_id = ?1 AND name = ?2");
  make(delete_blobs, "DELETE FROM trial_blobs WHERE trial_id = ?1");
  // Both ends through the primary key: O(log n), not a scan of the trial.
  make(time_range,
       "SELECT (SELECT t_s FROM samples WHERE trial_id = ?1 ORDER BY seq LIMIT 1), "
       "(SELECT t_s FROM samples WHERE trial_id = ?1 ORDER BY seq DESC LIMIT 1)");
  make(select_samples, kSampleSelect);
}

Database::Database(const std::filesystem::path& path, const DatabaseOptions& options)
    : impl_(std::make_unique<Impl>()) {
  sqlite3*& db = impl_->db;
  const int rc =
      sqlite3_open_v2(path.c_str(), &db, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX, nullptr);
  if (rc != SQLITE_OK) {
    const std::string message = db != nullptr ? sqlite3_errmsg(db) : sqlite3_errstr(rc);
    throw DbError("sqlite: cannot open " + path.string() + ": " + message, rc);
  }
  sqlite3_extended_result_codes(db, 1);
  try {
    configure(path, options);
  } catch (const DbError& e) {
    // SQLite's messages ("file is not a database") do not say which file.
    const std::string what = e.what();
    throw DbError(what.find(path.string()) == std::string::npos ? what + " (" + path.string() + ")" : what, e.code());
  }
}

void Database::configure(const std::filesystem::path& path, const DatabaseOptions& options) {
  sqlite3*& db = impl_->db;
  check(db, sqlite3_busy_timeout(db, options.busy_timeout_ms), "busy_timeout");
  // A read-only file (permissions, an immutable file, a read-only mount) opens read-only without
  // an error. Every step below that writes would fail: they are left out and the owner is told
  // (read_only()); such a file must already have the latest schema.
  if (sqlite3_db_readonly(db, "main") == 1) {
    exec(db, "PRAGMA foreign_keys = ON");
    const int version = user_version(db);
    if (version != kSchemaVersion)
      throw DbError("sqlite: " + path.string() + " is read-only and needs schema version " +
                        std::to_string(kSchemaVersion) + " (it has " + std::to_string(version) + ")",
                    SQLITE_READONLY);
    impl_->prepare();
    return;
  }
  // 32 KiB pages: a sample row is ~300 bytes and the log is appended and scanned in order; big
  // pages take a sixth of the read/write system calls of the default 4 KiB (measured on 50k-row
  // inserts and exports). Only takes effect while the file is empty, before the first table.
  exec(db, "PRAGMA page_size = 32768");
  exec(db, "PRAGMA cache_size = -8192");  // KiB
  // Statement journals (a multi-row INSERT opens one) in memory: on disk they spill at 64 KiB,
  // two big pages, and cost a write per page touched.
  exec(db, "PRAGMA temp_store = MEMORY");
  exec(db, "PRAGMA foreign_keys = ON");
  const std::string journal = pragma_text(db, "journal_mode = WAL");
  if (journal != "wal" && journal != "memory") {
    throw DbError("sqlite: " + path.string() + ": cannot switch to WAL (journal_mode is '" + journal + "')", 0);
  }
  exec(db, "PRAGMA synchronous = NORMAL");
  impl_->migrate();
  impl_->prepare();
  if (options.recover_running) impl_->recover();
}

Database::Database(Database&&) noexcept = default;
Database& Database::operator=(Database&&) noexcept = default;
Database::~Database() = default;

int Database::migrations_applied() const noexcept { return impl_->migrations_applied; }
int Database::recovered_trials() const noexcept { return impl_->recovered_trials; }
int Database::schema_version() { return user_version(impl_->db); }
std::string Database::integrity_check() { return pragma_text(impl_->db, "integrity_check"); }

std::int64_t Database::create_trial(const TrialInfo& info) {
  check_fmas(info.fmas);
  Use use(impl_->insert_trial);
  use.bind(1, std::string_view(info.name))
      .bind(2, std::string_view(info.preset))
      .bind(3, std::string_view(info.plant))
      .bind_static(4, control::to_string(info.estimator))
      .bind(5, info.fmas)
      .bind(6, info.true_tip ? 1 : 0)
      .bind(7, std::string_view(info.config_json))
      .run();
  return sqlite3_last_insert_rowid(impl_->db);
}

bool Database::finish_trial(std::int64_t id, TrialStatus status, std::string_view metrics_json,
                            std::int64_t dropped_samples, std::string_view end_reason) {
  if (status == TrialStatus::kRunning)
    throw std::invalid_argument("finish_trial: the final status cannot be 'running'");
  Use use(impl_->finish_trial);
  use.bind(1, id).bind_static(2, to_string(status)).bind(4, dropped_samples);
  if (metrics_json.empty()) {
    use.bind_null(3);
  } else {
    use.bind(3, metrics_json);
  }
  if (end_reason.empty()) {
    use.bind_null(5);
  } else {
    use.bind(5, end_reason);
  }
  use.run();
  return sqlite3_changes(impl_->db) > 0;
}

bool Database::set_end_counts(std::int64_t id, std::int64_t dropped_samples, std::int64_t stored_samples) {
  Use(impl_->set_end_counts).bind(1, id).bind(2, dropped_samples).bind(3, stored_samples).run();
  return sqlite3_changes(impl_->db) > 0;
}

bool Database::set_dropped_samples(std::int64_t id, std::int64_t dropped_samples) {
  Use(impl_->set_dropped).bind(1, id).bind(2, dropped_samples).run();
  return sqlite3_changes(impl_->db) > 0;
}

std::optional<TrialRecord> Database::get_trial(std::int64_t id) {
  Use use(impl_->get_trial);
  use.bind(1, id);
  if (!use.step()) return std::nullopt;
  return read_trial(use);
}

std::vector<TrialRecord> Database::list_trials() {
  std::vector<TrialRecord> out;
  Use use(impl_->list_trials);
  while (use.step()) out.push_back(read_trial(use));
  return out;
}

std::vector<TrialRecord> Database::list_trials(int limit, std::optional<std::int64_t> before) {
  if (limit < 1) throw std::invalid_argument("list_trials: limit must be >= 1");
  std::vector<TrialRecord> out;
  Use use(impl_->list_trials_page);
  use.bind(1, static_cast<std::int64_t>(limit)).bind(2, before.value_or(std::numeric_limits<std::int64_t>::max()));
  while (use.step()) out.push_back(read_trial(use));
  return out;
}

std::int64_t Database::trial_count() {
  Use use(impl_->count_trials);
  return use.step() ? use.int64(0) : 0;
}

bool Database::read_only() const noexcept { return sqlite3_db_readonly(impl_->db, "main") == 1; }

bool Database::delete_trial(std::int64_t id) {
  Transaction txn(*this);
  Use(impl_->delete_samples).bind(1, id).run();
  Use(impl_->delete_events).bind(1, id).run();
  Use(impl_->delete_blobs).bind(1, id).run();
  Use(impl_->delete_trial).bind(1, id).run();
  const bool existed = sqlite3_changes(impl_->db) > 0;
  txn.commit();
  return existed;
}

std::int64_t Database::add_event(std::optional<std::int64_t> trial_id, std::string_view kind,
                                 std::string_view payload_json, std::optional<double> t_s) {
  Use use(impl_->insert_event);
  if (trial_id) {
    use.bind(1, *trial_id);
  } else {
    use.bind_null(1);
  }
  if (t_s) {
    use.bind(2, *t_s);
  } else {
    use.bind_null(2);
  }
  use.bind(3, kind).bind(4, payload_json.empty() ? std::string_view("{}") : payload_json).run();
  return sqlite3_last_insert_rowid(impl_->db);
}

std::vector<EventRecord> Database::list_events(std::optional<std::int64_t> trial_id) {
  std::vector<EventRecord> out;
  Use use(trial_id ? impl_->list_trial_events : impl_->list_events);
  if (trial_id) use.bind(1, *trial_id);
  while (use.step()) {
    EventRecord e;
    e.id = use.int64(0);
    if (!use.is_null(1)) e.trial_id = use.int64(1);
    if (!use.is_null(2)) e.t_s = use.real(2);
    e.wall_time = use.text(3);
    e.kind = use.text(4);
    e.payload_json = use.text(5);
    out.push_back(std::move(e));
  }
  return out;
}

void Database::insert_samples(std::int64_t trial_id, std::span<const control::Sample> samples) {
  if (samples.empty()) return;
  std::optional<Transaction> txn;
  if (sqlite3_get_autocommit(impl_->db) != 0) txn.emplace(*this);
  sqlite3* const db = impl_->db;
  // Refused: the statements are OR ROLLBACK, so a failure ends the whole transaction; an
  // unknown trial ends it too, for the same all-or-nothing answer.
  const auto refuse = [&](const std::string& what, const std::string& message, int code) {
    impl_->rollback_quietly();
    throw DbError("sqlite: " + what + " of trial " + std::to_string(trial_id) + ": " + message, code);
  };
  {
    Use exists(impl_->trial_exists);
    exists.bind(1, trial_id);
    if (!exists.step()) refuse("insert samples", "no such trial", SQLITE_CONSTRAINT_FOREIGNKEY);
  }
  std::size_t done = 0;
  while (done < samples.size()) {
    const bool many = samples.size() - done >= kRowsPerInsert;
    if (many && impl_->insert_samples.get() == nullptr) {
      impl_->insert_samples = Statement(db, sample_insert_sql(kRowsPerInsert));
    }
    sqlite3_stmt* const stmt = many ? impl_->insert_samples.get() : impl_->insert_sample.get();
    const std::size_t rows = many ? kRowsPerInsert : 1;
    int rc = sqlite3_bind_int64(stmt, 1, trial_id);
    for (std::size_t r = 0; r < rows; ++r) rc |= bind_sample(stmt, static_cast<int>(r), samples[done + r]);
    if (rc != SQLITE_OK || sqlite3_step(stmt) != SQLITE_DONE) {
      const std::string what = "insert samples seq " + std::to_string(samples[done].seq) + ".." +
                               std::to_string(samples[done + rows - 1].seq);
      const std::string message = sqlite3_errmsg(db);
      const int code = sqlite3_extended_errcode(db);
      sqlite3_reset(stmt);
      refuse(what, message, code);
    }
    sqlite3_reset(stmt);
    done += rows;
  }
  if (txn) txn->commit();
}

std::int64_t Database::sample_count(std::int64_t trial_id) {
  Use use(impl_->count_samples);
  use.bind(1, trial_id);
  return use.step() ? use.int64(0) : 0;
}

bool Database::put_trial_blob(std::int64_t trial_id, std::string_view name, std::span<const std::uint8_t> data) {
  {
    Use exists(impl_->trial_exists);
    exists.bind(1, trial_id);
    if (!exists.step()) return false;
  }
  Use(impl_->put_blob).bind(1, trial_id).bind(2, name).bind_blob(3, data).run();
  return true;
}

std::optional<std::vector<std::uint8_t>> Database::trial_blob(std::int64_t trial_id, std::string_view name) {
  Use use(impl_->get_blob);
  use.bind(1, trial_id).bind(2, name);
  if (!use.step()) return std::nullopt;
  const std::span<const std::uint8_t> data = use.blob(0);
  return std::vector<std::uint8_t>(data.begin(), data.end());
}

std::optional<std::pair<double, double>> Database::time_range(std::int64_t trial_id) {
  Use use(impl_->time_range);
  use.bind(1, trial_id);
  if (!use.step() || use.is_null(0) || use.is_null(1)) return std::nullopt;
  return std::pair<double, double>{use.real(0), use.real(1)};
}

std::int64_t Database::for_each_sample(std::int64_t trial_id,
                                       const std::function<void(const control::Sample&)>& visit) {
  const std::optional<TrialRecord> trial = get_trial(trial_id);
  if (!trial) return 0;
  Use use(impl_->select_samples);
  use.bind(1, trial_id);
  control::Sample s;
  std::int64_t n = 0;
  while (use.step()) {
    read_sample(use, trial->fmas, trial->true_tip, s);
    visit(s);
    ++n;
  }
  return n;
}

std::int64_t Database::for_each_sample_block(std::int64_t trial_id,
                                             const std::function<bool(std::span<const control::Sample>)>& visit) {
  const std::optional<TrialRecord> trial = get_trial(trial_id);
  if (!trial) return 0;
  Use use(impl_->select_samples);
  use.bind(1, trial_id);
  std::int64_t n = 0;
  SamplePipe pipe(use, trial->fmas, trial->true_tip);
  for (std::span<const control::Sample> block = pipe.next(); !block.empty(); block = pipe.next()) {
    n += static_cast<std::int64_t>(block.size());
    if (!visit(block)) break;
  }
  return n;
}

bool Database::export_csv(std::int64_t trial_id, std::ostream& out) {
  const std::optional<TrialRecord> trial = get_trial(trial_id);
  if (!trial) return false;
  CsvWriter csv(out, trial->fmas, trial->true_tip);
  csv.header();
  Use use(impl_->select_samples);
  use.bind(1, trial_id);
  {
    SamplePipe pipe(use, trial->fmas, trial->true_tip);
    for (std::span<const control::Sample> block = pipe.next(); !block.empty(); block = pipe.next()) {
      for (const control::Sample& s : block) csv.row(s);
      // A client gone mid-download ends the export soon, not after the last row.
      if (!out) throw std::ios_base::failure("CSV: writing the stream failed");
    }
  }
  csv.flush();
  return true;
}

bool Database::export_json(std::int64_t trial_id, std::ostream& out) {
  const std::optional<TrialRecord> trial = get_trial(trial_id);
  if (!trial) return false;
  JsonOut json(out);
  json.put(R"({"trial":)");
  json.put(to_json(*trial));
  json.put(R"(,"columns":)");
  json.put(nlohmann::json(sample_columns(trial->fmas, trial->true_tip)).dump());
  json.put(R"(,"samples":[)");
  const auto put = [&json](double v) {
    json.put(',');
    json.number(v);
  };
  // One row in the order of the columns.
  const auto row = [&](const control::Sample& s) {
    json.put('[');
    json.number(s.seq);
    put(s.t_s);
    json.put(",\"");
    json.put(control::to_string(s.mode));
    json.put("\",\"");
    json.put(control::to_string(s.estimator));
    json.put('"');
    for (int i = 0; i < 3; ++i) put(s.tip_m[i]);
    for (int i = 0; i < 3; ++i) put(s.target_m[i]);
    for (int j = 0; j < s.fmas; ++j) {
      const control::FmaEstimate& e = s.fma[static_cast<std::size_t>(j)];
      const control::FmaCommand& c = s.command[static_cast<std::size_t>(j)];
      for (const double v : {e.theta_rad, e.phi_rad, e.theta_hat_rad, e.phi_hat_rad, c.u, e.delta_hat}) put(v);
      for (const double p : c.pressure_kpa) put(p);
    }
    if (trial->true_tip) {
      for (int i = 0; i < 3; ++i) {
        if (s.has_true_tip) {
          put(s.true_tip_m[i]);
        } else {
          json.put(",null");
        }
      }
    }
    json.put(']');
  };
  Use use(impl_->select_samples);
  use.bind(1, trial_id);
  {
    SamplePipe pipe(use, trial->fmas, trial->true_tip);
    bool first = true;
    for (std::span<const control::Sample> block = pipe.next(); !block.empty(); block = pipe.next()) {
      for (const control::Sample& s : block) {
        if (!first) json.put(',');
        first = false;
        row(s);
        json.maybe_write();
      }
    }
  }
  json.put("]}");
  json.flush();
  return true;
}

Database::Transaction::Transaction(Database& db) : db_(&db) { db.impl_->begin_immediate(); }

Database::Transaction::~Transaction() {
  if (!done_) db_->impl_->rollback_quietly();
}

void Database::Transaction::commit() {
  db_->impl_->commit_now();
  done_ = true;
}

}  // namespace softarm::db
