#include "db/writer.hpp"

#include <algorithm>
#include <bit>
#include <optional>
#include <span>
#include <stdexcept>

namespace softarm::db {
namespace {

// One transaction takes at most this many entries, so a backlog after a stall commits in
// bounded steps (and flush waiters see progress).
constexpr std::uint64_t kMaxBatchEntries = 8192;

double seconds(std::chrono::steady_clock::duration d) { return std::chrono::duration<double>(d).count(); }

void store_max(std::atomic<double>& target, double value) noexcept {
  double seen = target.load(std::memory_order_relaxed);
  while (value > seen && !target.compare_exchange_weak(seen, value, std::memory_order_relaxed)) {
  }
}

void store_max(std::atomic<std::uint64_t>& target, std::uint64_t value) noexcept {
  std::uint64_t seen = target.load(std::memory_order_relaxed);
  while (value > seen && !target.compare_exchange_weak(seen, value, std::memory_order_release)) {
  }
}

// Producer-side counters have one writer: a relaxed load + store is enough and cheaper than a
// locked read-modify-write.
void bump(std::atomic<std::int64_t>& counter) noexcept {
  counter.store(counter.load(std::memory_order_relaxed) + 1, std::memory_order_relaxed);
}

std::size_t checked_capacity(const TrialWriterOptions& options) {
  if (options.capacity == 0) throw std::invalid_argument("TrialWriter: capacity must be > 0");
  if (options.batch_samples == 0) throw std::invalid_argument("TrialWriter: batch_samples must be > 0");
  return options.capacity;
}

DatabaseOptions writer_db_options(const TrialWriterOptions& options) {
  DatabaseOptions o;
  o.recover_running = false;
  o.busy_timeout_ms = options.busy_timeout_ms;
  return o;
}

}  // namespace

TrialWriter::TrialWriter(const std::filesystem::path& db_path, const TrialWriterOptions& options)
    : options_(options),
      capacity_(checked_capacity(options)),
      ring_(std::bit_ceil(capacity_ + kMarkerSlots)),
      // Value-initialised: every page is touched here, not on the loop's first push.
      samples_(std::make_unique<control::Sample[]>(ring_.slots())),
      tags_(std::make_unique<Tag[]>(ring_.slots())),
      db_(db_path, writer_db_options(options)) {
  thread_ = std::thread([this] { run(); });
}

TrialWriter::~TrialWriter() { stop(); }

void TrialWriter::begin_trial(std::int64_t trial_id) noexcept {
  if (trial_id_ != 0) end_trial();
  trial_id_ = trial_id;
  trial_pushed_ = 0;
  trial_dropped_ = 0;
}

bool TrialWriter::push(const control::Sample& sample) noexcept {
  if (trial_id_ == 0) {
    bump(ignored_);
    return false;
  }
  // Samples fill at most capacity_ slots: the rest of the ring is kept for end markers.
  if (stopping_.load(std::memory_order_relaxed) || !ring_.reserve(capacity_)) {
    ++trial_dropped_;
    bump(dropped_);
    return false;
  }
  const std::size_t slot = ring_.slot(ring_.next());
  samples_[slot] = sample;
  tags_[slot] = Tag{Kind::kSample, trial_id_, 0};
  ring_.publish();
  ++trial_pushed_;
  bump(pushed_);
  return true;
}

TrialEnd TrialWriter::end_trial() noexcept {
  TrialEnd end;
  if (trial_id_ == 0) return end;
  end.trial_id = trial_id_;
  end.pushed = trial_pushed_;
  end.dropped = trial_dropped_;
  if (ring_.reserve(ring_.slots())) {
    tags_[ring_.slot(ring_.next())] = Tag{Kind::kEndTrial, trial_id_, trial_dropped_, trial_pushed_};
    ring_.publish();
    end.marker_queued = true;
  }
  trial_id_ = 0;
  trial_pushed_ = 0;
  trial_dropped_ = 0;
  return end;
}

bool TrialWriter::flush(std::chrono::milliseconds timeout) {
  const std::uint64_t target = ring_.published();
  const auto done = [&] { return ring_.released() >= target; };
  if (done()) return true;
  {
    std::lock_guard lock(mutex_);  // the writer checks flush_target_ under it before sleeping
    store_max(flush_target_, target);
  }
  wake_.notify_one();
  std::unique_lock lock(mutex_);
  committed_.wait_for(lock, timeout, [&] { return done() || stopped_.load(std::memory_order_acquire); });
  return done();
}

void TrialWriter::stop() {
  {
    std::lock_guard lock(mutex_);
    stopping_.store(true, std::memory_order_relaxed);
  }
  wake_.notify_one();
  if (thread_.joinable()) thread_.join();
  // A push that raced with the shutdown is stranded: count it, never lose it silently.
  const std::uint64_t head = ring_.published();
  const std::uint64_t tail = ring_.released();
  if (head != tail) {
    std::int64_t stranded = 0;
    for (std::uint64_t i = tail; i != head; ++i) stranded += tags_[ring_.slot(i)].kind == Kind::kSample ? 1 : 0;
    lost_.fetch_add(stranded, std::memory_order_relaxed);
    ring_.release(head);
  }
  {
    std::lock_guard lock(mutex_);
    stopped_.store(true, std::memory_order_release);
  }
  committed_.notify_all();
}

TrialWriterStats TrialWriter::stats() const noexcept {
  TrialWriterStats s;
  s.pushed = pushed_.load(std::memory_order_relaxed);
  s.dropped = dropped_.load(std::memory_order_relaxed);
  s.ignored = ignored_.load(std::memory_order_relaxed);
  s.written = written_.load(std::memory_order_relaxed);
  s.rejected = rejected_.load(std::memory_order_relaxed);
  s.lost = lost_.load(std::memory_order_relaxed);
  s.queue_depth = static_cast<std::int64_t>(ring_.size());
  s.commits = commits_.load(std::memory_order_relaxed);
  s.write_errors = write_errors_.load(std::memory_order_relaxed);
  s.failing = failing_.load(std::memory_order_relaxed);
  s.last_error_code = last_error_code_.load(std::memory_order_relaxed);
  s.last_batch_samples = last_batch_samples_.load(std::memory_order_relaxed);
  s.last_batch_latency_s = last_batch_latency_s_.load(std::memory_order_relaxed);
  s.max_batch_latency_s = max_batch_latency_s_.load(std::memory_order_relaxed);
  s.max_commit_delay_s = max_commit_delay_s_.load(std::memory_order_relaxed);
  return s;
}

std::string TrialWriter::last_error() const {
  std::lock_guard lock(mutex_);
  return last_error_;
}

void TrialWriter::record_error(const std::string& what, int code) {
  write_errors_.fetch_add(1, std::memory_order_relaxed);
  last_error_code_.store(code, std::memory_order_relaxed);
  std::lock_guard lock(mutex_);
  last_error_ = what;
}

void TrialWriter::sleep_until_woken(Clock::time_point deadline) {
  std::unique_lock lock(mutex_);
  wake_.wait_until(lock, deadline, [this] {
    return stopping_.load(std::memory_order_relaxed) ||
           flush_target_.load(std::memory_order_acquire) > ring_.released();
  });
}

void TrialWriter::publish_tail(std::uint64_t tail) {
  ring_.release(tail);
  {
    std::lock_guard lock(mutex_);  // a flush() between its check and its wait sees the new tail
  }
  committed_.notify_all();
}

void TrialWriter::run() {
  std::optional<Clock::time_point> waiting_since;  // when the writer first saw the oldest entry
  std::optional<Clock::time_point> give_up_at;     // set once stopping
  auto backoff = std::chrono::milliseconds(5);
  for (;;) {
    const bool stopping = stopping_.load(std::memory_order_relaxed);
    const std::uint64_t tail = ring_.released();
    const std::uint64_t head = ring_.published();
    const Clock::time_point now = Clock::now();
    if (stopping && !give_up_at) give_up_at = now + options_.stop_timeout;
    if (head == tail) {
      if (stopping) return;
      sleep_until_woken(now + options_.poll_interval);
      continue;
    }
    if (!waiting_since) waiting_since = now;
    const std::uint64_t n = head - tail;
    const Clock::time_point due_at = *waiting_since + options_.commit_interval;
    if (!stopping && n < options_.batch_samples && now < due_at &&
        flush_target_.load(std::memory_order_acquire) <= tail) {
      sleep_until_woken(std::min(now + options_.poll_interval, due_at));
      continue;
    }

    const std::uint64_t take = std::min(n, kMaxBatchEntries);
    bool ok = false;
    try {
      const std::int64_t written = commit_batch(tail, take);
      note_commit(written, now, *waiting_since);
      observe(tail, take);
      publish_tail(tail + take);
      ok = true;
    } catch (const DbError& e) {
      record_error(e.what(), e.code());
      // Refused data fails again on retry: skip what SQLite refuses, one entry at a time.
      if (e.is_constraint()) {
        try {
          commit_one_by_one(tail, take, *waiting_since);
          ok = true;
        } catch (const DbError& again) {
          record_error(again.what(), again.code());
        } catch (const std::exception& again) {
          record_error(again.what(), 0);
        }
      }
    } catch (const std::exception& e) {
      record_error(e.what(), 0);
    }
    if (ok) {
      failing_.store(0, std::memory_order_relaxed);
    } else {
      failing_.fetch_add(1, std::memory_order_relaxed);
      if (stopping && Clock::now() >= *give_up_at) {
        const std::uint64_t from = ring_.released();
        std::int64_t left = 0;
        for (std::uint64_t i = from; i != head; ++i) left += tags_[ring_.slot(i)].kind == Kind::kSample ? 1 : 0;
        lost_.fetch_add(left, std::memory_order_relaxed);
        publish_tail(head);
        return;
      }
      // The entries stay in the ring; new samples drop (counted) once it is full.
      std::this_thread::sleep_for(backoff);
      backoff = std::min(backoff * 2, std::chrono::milliseconds(100));
      continue;
    }
    backoff = std::chrono::milliseconds(5);
    // Entries that arrived during the commit are first seen on the next pass.
    waiting_since.reset();
  }
}

void TrialWriter::note_commit(std::int64_t samples, Clock::time_point begin, Clock::time_point oldest) noexcept {
  const Clock::time_point end = Clock::now();
  const double latency = seconds(end - begin);
  written_.fetch_add(samples, std::memory_order_relaxed);
  commits_.fetch_add(1, std::memory_order_relaxed);
  last_batch_samples_.store(samples, std::memory_order_relaxed);
  last_batch_latency_s_.store(latency, std::memory_order_relaxed);
  store_max(max_batch_latency_s_, latency);
  store_max(max_commit_delay_s_, seconds(begin - oldest));
}

std::int64_t TrialWriter::commit_batch(std::uint64_t tail, std::uint64_t n) {
  std::int64_t written = 0;
  std::vector<std::int64_t> ended;  // trials whose end marker is in this batch
  Database::Transaction txn(db_);
  const std::uint64_t end = tail + n;
  for (std::uint64_t i = tail; i != end;) {
    const Tag& tag = tags_[ring_.slot(i)];
    if (tag.kind == Kind::kEndTrial) {
      const auto it = rejected_by_trial_.find(tag.trial_id);
      const std::int64_t rejected = it == rejected_by_trial_.end() ? 0 : it->second;
      db_.set_end_counts(tag.trial_id, tag.dropped + rejected, tag.pushed - rejected);
      ended.push_back(tag.trial_id);
      ++i;
      continue;
    }
    // A run of samples of one trial, contiguous in memory (it stops at the ring's wrap).
    const std::uint64_t limit = std::min<std::uint64_t>(end, i + (ring_.slots() - ring_.slot(i)));
    std::uint64_t j = i + 1;
    while (j != limit && tags_[ring_.slot(j)].kind == Kind::kSample && tags_[ring_.slot(j)].trial_id == tag.trial_id)
      ++j;
    db_.insert_samples(tag.trial_id,
                       std::span<const control::Sample>(&samples_[ring_.slot(i)], static_cast<std::size_t>(j - i)));
    written += static_cast<std::int64_t>(j - i);
    i = j;
  }
  txn.commit();
  for (const std::int64_t trial : ended) rejected_by_trial_.erase(trial);
  return written;
}

void TrialWriter::observe(std::uint64_t tail, std::uint64_t n) noexcept {
  if (options_.observer == nullptr) return;
  for (std::uint64_t i = tail; i != tail + n; ++i) {
    const Tag& tag = tags_[ring_.slot(i)];
    if (tag.kind == Kind::kEndTrial) {
      options_.observer->trial_closed(tag.trial_id);
    } else {
      options_.observer->committed(tag.trial_id, samples_[ring_.slot(i)]);
    }
  }
}

void TrialWriter::commit_one_by_one(std::uint64_t tail, std::uint64_t n, Clock::time_point oldest) {
  for (std::uint64_t i = tail; i != tail + n; ++i) {
    const Tag& tag = tags_[ring_.slot(i)];
    const Clock::time_point begin = Clock::now();
    if (tag.kind == Kind::kEndTrial) {
      const auto it = rejected_by_trial_.find(tag.trial_id);
      const std::int64_t rejected = it == rejected_by_trial_.end() ? 0 : it->second;
      db_.set_end_counts(tag.trial_id, tag.dropped + rejected, tag.pushed - rejected);
      rejected_by_trial_.erase(tag.trial_id);
      observe(i, 1);
    } else {
      try {
        db_.insert_samples(tag.trial_id, std::span<const control::Sample>(&samples_[ring_.slot(i)], 1));
        note_commit(1, begin, oldest);
        observe(i, 1);
      } catch (const DbError& e) {
        if (!e.is_constraint()) throw;
        ++rejected_by_trial_[tag.trial_id];
        rejected_.fetch_add(1, std::memory_order_relaxed);
      }
    }
    // Each entry is its own transaction: a failure later on does not repeat this one.
    publish_tail(i + 1);
  }
}

}  // namespace softarm::db
