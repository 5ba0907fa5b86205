// The trial log (SPEC §6): one SQLite file in WAL mode holding trials, their samples and events.
//
// Time stamps (trials.started_at / ended_at, events.wall_time) are ISO-8601 UTC text with
// milliseconds, "2025-01-31T12:34:56.789Z": readable in the sqlite3 shell, sortable as text, and
// understood by SQLite's date functions. Trial-relative time is `t_s` (seconds, REAL).
//
// Samples are stored one column per SPEC §6 sample column (the names of db::sample_columns) for
// two FMAs plus true_tip_*; a 1-FMA trial leaves the FMA 2 columns NULL, a trial without a true
// tip leaves true_tip_* NULL. SQLite stores NaN as NULL, so a NaN reads back as NaN (a NaN true
// tip reads back as "no true tip" only if all three coordinates are NaN); SQLite keeps a REAL
// without fraction as an integer, so -0.0 reads back as 0.0. Every other double is exact.
// Sample fields that are not SPEC columns (theta_dot, command phi, saturation) are not stored.
//
// Errors: the constructor throws DbError when the file cannot be opened, configured or
// migrated. Every other method throws DbError when SQLite fails; "not found" is not an error
// (std::optional / false). Export stream failures throw std::ios_base::failure.
//
// Threads: one Database is one connection and is not thread-safe. Use one per thread: WAL lets
// readers (exports, plots, listing) run alongside the one writer (db::TrialWriter opens its own).
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <optional>
#include <ostream>
#include <span>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "control/types.hpp"

namespace softarm::db {

class DbError : public std::runtime_error {
 public:
  // code: SQLite's extended result code (0 when the error is ours, e.g. a newer schema).
  DbError(const std::string& what, int code);
  int code() const noexcept { return code_; }
  // SQLITE_CONSTRAINT and friends: the data was refused; retrying the same data fails again.
  bool is_constraint() const noexcept;

 private:
  int code_;
};

// kFailed: the server could not keep logging the trial (disk full or failing) and ended it.
// SQLite codes (extended or primary) that mean the storage itself failed: disk full, I/O error,
// read-only, cannot open, corrupt, not a database, permission. Retrying the same write will not
// help until someone frees space or mends the file.
bool is_storage_error(int code) noexcept;

enum class TrialStatus : std::uint8_t { kRunning, kCompleted, kStopped, kAborted, kEstop, kFault, kFailed };

const char* to_string(TrialStatus status) noexcept;  // "running", "completed", ...
std::optional<TrialStatus> parse_trial_status(std::string_view text) noexcept;
std::optional<control::EstimatorKind> parse_estimator(std::string_view text) noexcept;
std::optional<control::Mode> parse_mode(std::string_view text) noexcept;

// What the server knows when a trial starts.
struct TrialInfo {
  std::string name;
  std::string preset;                                                    // e.g. "fma-1"
  std::string plant = "sim";                                             // "sim" | "hardware"
  control::EstimatorKind estimator = control::EstimatorKind::kIntegral;  // at the start
  int fmas = 1;                    // 1..control::kMaxFmas: the FMA columns of the exports
  bool true_tip = false;           // the plant logs its true tip (true_tip_* columns)
  std::string config_json = "{}";  // gains, estimator parameters, target...; valid JSON
};

struct TrialRecord {
  std::int64_t id = 0;
  std::string name;
  TrialStatus status = TrialStatus::kRunning;
  std::string started_at;               // ISO-8601 UTC
  std::optional<std::string> ended_at;  // unset while running
  std::string preset;
  std::string plant;
  control::EstimatorKind estimator = control::EstimatorKind::kIntegral;
  int fmas = 1;
  bool true_tip = false;
  std::string config_json;
  std::optional<std::string> metrics_json;  // set by finish_trial
  std::int64_t dropped_samples = 0;         // samples the writer could not keep
  std::optional<std::string> end_reason;    // why it ended (set by finish_trial), if more than its status
  // The samples the writer committed, set at the trial's end (unset before, and for trials not
  // logged by the writer: count them with sample_count()).
  std::optional<std::int64_t> stored_samples;
};

// The trial as a JSON object (the "trial" of export_json, and what the API returns):
// {"id","name","status","started_at","ended_at"|null,"preset","plant","estimator","fmas",
// "true_tip","config":{...},"metrics":{...}|null,"dropped_samples","end_reason"|null}.
std::string to_json(const TrialRecord& trial);

struct EventRecord {
  std::int64_t id = 0;
  std::optional<std::int64_t> trial_id;  // unset: not about a trial
  std::optional<double> t_s;             // trial (or loop) time, when the event has one
  std::string wall_time;                 // ISO-8601 UTC
  std::string kind;                      // "trial_started", "trial_aborted", "estop", ...
  std::string payload_json;
};

struct DatabaseOptions {
  // Mark trials left 'running' by a previous process 'aborted' (samples kept). Only the owner
  // of the log (the server) does this; a second connection to a live log must not.
  bool recover_running = true;
  int busy_timeout_ms = 5000;  // how long a statement waits for another connection's lock

  // A second connection to a log that a server may be writing right now (downloads, figures,
  // `softarm export`, `simulate --db`): it leaves that server's running trials alone.
  static DatabaseOptions second_connection() {
    DatabaseOptions options;
    options.recover_running = false;
    return options;
  }
};

class Database {
 public:
  // Latest schema version (PRAGMA user_version); version 1 creates the tables.
  static constexpr int kSchemaVersion = 4;

  // Opens (creating if needed) the file, sets WAL, synchronous=NORMAL, busy_timeout and
  // foreign keys, applies the pending migrations (each in its own transaction), then recovers
  // crashed trials (see DatabaseOptions). Throws DbError, also for a file whose schema is newer
  // than kSchemaVersion.
  explicit Database(const std::filesystem::path& path, const DatabaseOptions& options = {});
  Database(const Database&) = delete;
  Database& operator=(const Database&) = delete;
  Database(Database&&) noexcept;
  Database& operator=(Database&&) noexcept;
  ~Database();

  // What open did.
  int migrations_applied() const noexcept;  // 0 when the file was already up to date
  int recovered_trials() const noexcept;    // trials turned 'aborted' by crash recovery
  int schema_version();                     // PRAGMA user_version
  std::string integrity_check();            // PRAGMA integrity_check: "ok" when healthy

  // Trials. create_trial starts one with status 'running' and returns its id (throws
  // std::invalid_argument on bad fmas). finish_trial ends a running trial with a final status
  // (not kRunning: std::invalid_argument) and returns false if no running trial has that id;
  // dropped_samples never lowers the count the writer stored (it may have counted refusals too).
  std::int64_t create_trial(const TrialInfo& info);
  bool finish_trial(std::int64_t id, TrialStatus status, std::string_view metrics_json, std::int64_t dropped_samples,
                    std::string_view end_reason = {});
  // Stores the dropped-sample count of a trial (the writer does at end of trial); false if no
  // such trial.
  bool set_dropped_samples(std::int64_t id, std::int64_t dropped_samples);
  // The writer, at a trial's end marker: its dropped count and the samples it committed
  // (TrialRecord::stored_samples from then on); false if no such trial.
  bool set_end_counts(std::int64_t id, std::int64_t dropped_samples, std::int64_t stored_samples);
  std::optional<TrialRecord> get_trial(std::int64_t id);
  std::vector<TrialRecord> list_trials();  // by id
  // The newest `limit` (>= 1) trials with an id below `before` (all when unset), by id.
  std::vector<TrialRecord> list_trials(int limit, std::optional<std::int64_t> before = {});
  std::int64_t trial_count();
  // The file opened read-only (its permissions or mount): every write fails. Open then skips
  // migrations and crash recovery (and throws if the schema is not the latest).
  bool read_only() const noexcept;
  // Removes the trial, its samples and its events in one transaction; false if no such trial.
  bool delete_trial(std::int64_t id);

  // Events; returns the new event's id. payload_json must be valid JSON.
  std::int64_t add_event(std::optional<std::int64_t> trial_id, std::string_view kind,
                         std::string_view payload_json = "{}", std::optional<double> t_s = {});
  // Events of one trial, or every event when trial_id is unset; by id.
  std::vector<EventRecord> list_events(std::optional<std::int64_t> trial_id = {});

  // Samples. insert_samples stores all of them or none: it runs in its own transaction, or
  // inside the caller's when one is open (see Transaction). A duplicate seq or an unknown trial
  // throws DbError (is_constraint()) and rolls the transaction back, the caller's included.
  void insert_samples(std::int64_t trial_id, std::span<const control::Sample> samples);
  std::int64_t sample_count(std::int64_t trial_id);
  // Derived data kept with a trial under a name (replaced if it exists; removed with the
  // trial). put: false if there is no such trial.
  bool put_trial_blob(std::int64_t trial_id, std::string_view name, std::span<const std::uint8_t> data);
  std::optional<std::vector<std::uint8_t>> trial_blob(std::int64_t trial_id, std::string_view name);
  // t_s of the trial's first and last sample (by seq); nullopt without samples. O(log n).
  std::optional<std::pair<double, double>> time_range(std::int64_t trial_id);
  // Calls visit for every sample of the trial in seq order, one row at a time; returns how many.
  // The Sample is reused between calls. Sample::fmas and has_true_tip follow the trial.
  std::int64_t for_each_sample(std::int64_t trial_id, const std::function<void(const control::Sample&)>& visit);
  // As for_each_sample, a block at a time, read ahead on a helper thread as the exports do (the
  // span is valid until visit returns); visit returns false to stop. Returns the samples visited.
  std::int64_t for_each_sample_block(std::int64_t trial_id,
                                     const std::function<bool(std::span<const control::Sample>)>& visit);

  // Exports stream row by row (never the whole trial in memory); false if no such trial. A
  // helper thread reads the rows (blocks of 512) while the calling thread formats and writes
  // them, so an export keeps two cores busy; the stream is only touched by the caller.
  // CSV: db::CsvWriter with the trial's FMA count and true-tip columns (header included).
  bool export_csv(std::int64_t trial_id, std::ostream& out);
  // JSON: {"trial":{...TrialRecord, config and metrics as JSON...},"columns":[names as the
  // CSV],"samples":[[row],[row],...]}, rows in column order; NaN and infinities are null.
  bool export_json(std::int64_t trial_id, std::ostream& out);

  // An explicit transaction (BEGIN IMMEDIATE): groups several calls into one commit. Rolls
  // back when destroyed without commit(). Not nestable.
  class Transaction {
   public:
    explicit Transaction(Database& db);
    Transaction(const Transaction&) = delete;
    Transaction& operator=(const Transaction&) = delete;
    ~Transaction();
    void commit();

   private:
    Database* db_;
    bool done_ = false;
  };

 private:
  void configure(const std::filesystem::path& path, const DatabaseOptions& options);
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace softarm::db
