// The trial writer (SPEC §5, §6): the control loop hands every sample to one writer thread
// through a bounded lock-free single-producer single-consumer ring (rt::SpscIndex over the
// writer's own arrays); the thread commits them to SQLite in batched transactions. The loop
// thread never touches SQLite.
//
// Producer side (the control-loop thread, one thread only): begin_trial, push, end_trial. They
// are real-time safe: noexcept, no allocation, no lock, no system call, never block. A full ring
// drops the sample and counts it, per trial and in total; never silently.
// Anyone (any thread): flush, stop, stats.
//
// Every ring entry carries its trial id, so a trial switch needs no marker; end_trial puts an
// end marker in the ring (a few slots are kept for markers so a full ring still takes it) and
// the writer, after committing the trial's last sample, stores the trial's dropped count in
// trials.dropped_samples and the count it committed in trials.stored_samples (its status and metrics are the server's:
// Database::finish_trial).
//
// Write failures: a transient SQLite error (busy, I/O, disk full) rolls back and retries the
// same samples (they stay in the ring; new ones drop when it fills, counted). Samples SQLite
// refuses (duplicate seq, deleted trial) are skipped one by one, counted as rejected and added
// to the trial's dropped count.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <unordered_map>
#include <vector>

#include "control/types.hpp"
#include "db/database.hpp"
#include "rt/handoff.hpp"

namespace softarm::db {

// Sees every sample the writer has committed, and each trial's end marker, on the writer thread
// in ring order, once its transaction committed: what it derives (a figure's decimated copy)
// covers exactly what is stored. Not real-time; must not throw, and should be quick.
class CommitObserver {
 public:
  virtual ~CommitObserver() = default;
  virtual void committed(std::int64_t trial_id, const control::Sample& sample) noexcept = 0;
  virtual void trial_closed(std::int64_t trial_id) noexcept = 0;
};

struct TrialWriterOptions {
  // Samples the ring holds; the default keeps 8 s at 1 kHz while the disk stalls.
  std::size_t capacity = 8000;
  // A batch commits when this many samples are waiting...
  std::size_t batch_samples = 500;
  // ...or when its oldest sample has waited this long (SPEC: commits <= 100 ms apart).
  std::chrono::milliseconds commit_interval{50};
  // How often the thread looks at the ring: the producer never wakes it (flush and stop do).
  std::chrono::microseconds poll_interval{2000};
  // stop() gives up retrying a failing database after this long; what is left counts as lost.
  std::chrono::milliseconds stop_timeout{5000};
  int busy_timeout_ms = 5000;
  CommitObserver* observer = nullptr;  // outlives the writer
};

// Counters for /metrics; each is read atomically on its own (they are not one snapshot).
struct TrialWriterStats {
  std::int64_t pushed = 0;        // push() calls that were accepted into the ring
  std::int64_t dropped = 0;       // push() calls of a trial refused: ring full or stopped
  std::int64_t ignored = 0;       // push() calls with no trial open (nothing to log them to)
  std::int64_t written = 0;       // samples committed to the database
  std::int64_t rejected = 0;      // samples SQLite refused (counted in their trial's drops)
  std::int64_t lost = 0;          // samples still queued when stop() gave up
  std::int64_t queue_depth = 0;   // ring entries waiting
  std::int64_t commits = 0;       // transactions committed
  std::int64_t write_errors = 0;  // failed transactions (retried)
  std::int64_t failing = 0;       // failed transactions since the last that committed
  int last_error_code = 0;        // SQLite's extended code of the last failure (0: none)
  std::int64_t last_batch_samples = 0;
  double last_batch_latency_s = 0.0;  // BEGIN .. COMMIT of the last batch
  double max_batch_latency_s = 0.0;
  // Longest a sample waited from the writer first seeing it until the transaction that commits
  // it began (the batching cadence, SPEC: <= 100 ms); add max_batch_latency_s for durability.
  double max_commit_delay_s = 0.0;
};

// What end_trial reports.
struct TrialEnd {
  std::int64_t trial_id = 0;   // 0: no trial was open
  std::int64_t pushed = 0;     // samples of the trial accepted into the ring
  std::int64_t dropped = 0;    // samples of the trial refused (ring full)
  bool marker_queued = false;  // false only if even the kept marker slots were full
};

class TrialWriter {
 public:
  // Opens its own connection to the database file (no crash recovery: the owner did that) and
  // starts the thread. Throws DbError if the file cannot be opened, std::invalid_argument on a
  // zero capacity or batch size.
  explicit TrialWriter(const std::filesystem::path& db_path, const TrialWriterOptions& options = {});
  TrialWriter(const TrialWriter&) = delete;
  TrialWriter& operator=(const TrialWriter&) = delete;
  ~TrialWriter();  // stop()

  // Producer side, real-time safe. begin_trial closes an open trial first (as end_trial).
  void begin_trial(std::int64_t trial_id) noexcept;
  // false: the sample was not queued and is counted: dropped (ring full, writer stopped) or
  // ignored (no trial open).
  bool push(const control::Sample& sample) noexcept;
  TrialEnd end_trial() noexcept;
  std::int64_t current_trial() const noexcept { return trial_id_; }  // producer thread only

  // Waits until everything pushed before the call is committed (the thread commits at once
  // instead of waiting for the batch). false on timeout, or when the writer has stopped with
  // entries left.
  bool flush(std::chrono::milliseconds timeout = std::chrono::milliseconds(10000));
  // Drains and commits everything, then ends the thread; pushes afterwards are dropped.
  // Idempotent; call it from one thread, once the producer has stopped pushing (a push racing
  // with it is counted as lost).
  void stop();

  TrialWriterStats stats() const noexcept;
  std::size_t capacity() const noexcept { return capacity_; }
  // The last SQLite error the thread saw (empty if none); not real-time safe.
  std::string last_error() const;

 private:
  enum class Kind : std::uint8_t { kSample, kEndTrial };
  struct Tag {
    Kind kind = Kind::kSample;
    std::int64_t trial_id = 0;
    std::int64_t dropped = 0;  // kEndTrial: the trial's refused pushes
    std::int64_t pushed = 0;   // kEndTrial: the trial's accepted pushes
  };
  // The ring has at least this many slots beyond capacity_, which only end markers may use.
  static constexpr std::size_t kMarkerSlots = 8;

  using Clock = std::chrono::steady_clock;

  void run();
  // Commits entries [tail, tail + n) in one transaction and returns the samples written; throws
  // DbError and commits nothing if the database fails.
  std::int64_t commit_batch(std::uint64_t tail, std::uint64_t n);
  // The same, an entry per transaction, skipping (and counting) the samples SQLite refuses;
  // advances the tail entry by entry and throws on any other failure.
  void commit_one_by_one(std::uint64_t tail, std::uint64_t n, Clock::time_point oldest);
  void note_commit(std::int64_t samples, Clock::time_point begin, Clock::time_point oldest) noexcept;
  // Waits until the deadline, a flush() or stop().
  void sleep_until_woken(Clock::time_point deadline);
  void publish_tail(std::uint64_t tail);
  void record_error(const std::string& what, int code);
  // Tells the observer about entries [tail, tail + n), which have just committed.
  void observe(std::uint64_t tail, std::uint64_t n) noexcept;

  const TrialWriterOptions options_;
  const std::size_t capacity_;  // samples
  // The ring (rt/handoff.hpp): a power of two >= capacity_ + kMarkerSlots slots, held in two
  // parallel arrays so that a run of samples goes to SQLite as one contiguous span.
  rt::SpscIndex ring_;
  std::unique_ptr<control::Sample[]> samples_;
  std::unique_ptr<Tag[]> tags_;

  // Producer-owned.
  alignas(64) std::int64_t trial_id_ = 0;
  std::int64_t trial_pushed_ = 0;
  std::int64_t trial_dropped_ = 0;
  std::atomic<std::int64_t> pushed_{0};
  std::atomic<std::int64_t> dropped_{0};
  std::atomic<std::int64_t> ignored_{0};

  // Consumer-owned.
  alignas(64) std::atomic<std::int64_t> written_{0};
  std::atomic<std::int64_t> rejected_{0};
  std::atomic<std::int64_t> lost_{0};
  std::atomic<std::int64_t> commits_{0};
  std::atomic<std::int64_t> write_errors_{0};
  std::atomic<std::int64_t> failing_{0};
  std::atomic<int> last_error_code_{0};
  std::atomic<std::int64_t> last_batch_samples_{0};
  std::atomic<double> last_batch_latency_s_{0.0};
  std::atomic<double> max_batch_latency_s_{0.0};
  std::atomic<double> max_commit_delay_s_{0.0};
  std::unordered_map<std::int64_t, std::int64_t> rejected_by_trial_;  // until the trial's end marker

  alignas(64) std::atomic<bool> stopping_{false};
  std::atomic<bool> stopped_{false};
  std::atomic<std::uint64_t> flush_target_{0};  // commit at once until tail reaches it
  mutable std::mutex mutex_;                    // flush waiters and last_error_; never the producer
  std::condition_variable committed_;           // writer -> flush()
  std::condition_variable wake_;                // flush() / stop() -> writer
  std::string last_error_;

  Database db_;  // used by the writer thread only
  std::thread thread_;
};

}  // namespace softarm::db
