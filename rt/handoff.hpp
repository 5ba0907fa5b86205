// Lock-free handoffs between the control loop and the other threads (after realtime_tools):
// the loop never blocks, never allocates and never waits for a reader or a writer.
// Header-only, the standard library only (target softarm_rt): hardware/ (driver threads),
// server/ (the loop's command, event and state handoffs) and db/ (the trial writer's sample ring)
// use these and no copy of their own.
#pragma once

#include <array>
#include <atomic>
#include <cstddef>
#include <cstdint>

namespace softarm::rt {

// The positions of a single-producer single-consumer ring of `slots` entries (a power of two),
// for a ring whose storage its owner keeps (one array or several parallel ones: entry `p` lives
// in slot `slot(p)`). Positions count up from 0 and never wrap in practice (64 bits).
//
// Producer (one thread): reserve(limit), then write the entry at next(), then publish().
// Consumer (one thread): entries [released(), published()) are readable in place;
// release(p) hands the slots before p back to the producer. Everything is wait-free.
class SpscIndex {
 public:
  explicit SpscIndex(std::size_t slots) noexcept : mask_(slots - 1) {}

  std::size_t slots() const noexcept { return mask_ + 1; }
  std::size_t slot(std::uint64_t position) const noexcept { return static_cast<std::size_t>(position & mask_); }

  // Producer side. true if fewer than `limit` (<= slots()) entries are waiting, so next() is
  // free to write. A limit below slots() keeps the rest for pushes that pass a higher one (the
  // trial writer keeps slots for its end markers this way). Reads the consumer's position only
  // when the cached one says the ring is full.
  bool reserve(std::size_t limit) noexcept {
    const std::uint64_t head = head_.load(std::memory_order_relaxed);
    if (head - tail_cache_ < limit) return true;
    tail_cache_ = tail_.load(std::memory_order_acquire);
    return head - tail_cache_ < limit;
  }
  std::uint64_t next() const noexcept { return head_.load(std::memory_order_relaxed); }
  // The entry at next() becomes visible to the consumer.
  void publish() noexcept { head_.store(head_.load(std::memory_order_relaxed) + 1, std::memory_order_release); }

  // Consumer side (published() and released() may also be read by any thread, e.g. to wait
  // until a position has been consumed).
  std::uint64_t published() const noexcept { return head_.load(std::memory_order_acquire); }
  std::uint64_t released() const noexcept { return tail_.load(std::memory_order_acquire); }
  void release(std::uint64_t position) noexcept { tail_.store(position, std::memory_order_release); }

  // Entries waiting; from a third thread only an estimate.
  std::size_t size() const noexcept {
    const std::uint64_t tail = tail_.load(std::memory_order_acquire);
    const std::uint64_t head = head_.load(std::memory_order_acquire);
    return head > tail ? static_cast<std::size_t>(head - tail) : 0;
  }

 private:
  std::uint64_t mask_;
  // Producer-owned (the consumer only reads head_).
  alignas(64) std::atomic<std::uint64_t> head_{0};
  std::uint64_t tail_cache_ = 0;
  // Consumer-owned.
  alignas(64) std::atomic<std::uint64_t> tail_{0};
};

// Single producer, single consumer ring of trivially copyable items. push/pop are wait-free.
// Full: push returns false and the item is not queued (the caller counts or retries); empty:
// pop returns false.
template <typename T, std::size_t Capacity>
class SpscRing {
  static_assert(Capacity > 0 && (Capacity & (Capacity - 1)) == 0, "capacity must be a power of two");

 public:
  static constexpr std::size_t capacity() noexcept { return Capacity; }

  bool push(const T& item) noexcept { return push(item, Capacity); }
  // Queues only while fewer than `limit` (<= Capacity) items are waiting: a lower limit keeps
  // the last slots for pushes that pass a higher one.
  bool push(const T& item, std::size_t limit) noexcept {
    if (!index_.reserve(limit)) return false;
    items_[index_.slot(index_.next())] = item;
    index_.publish();
    return true;
  }
  bool pop(T& out) noexcept {
    const std::uint64_t tail = index_.released();
    if (tail == index_.published()) return false;
    out = items_[index_.slot(tail)];
    index_.release(tail + 1);
    return true;
  }
  std::size_t size() const noexcept { return index_.size(); }

 private:
  std::array<T, Capacity> items_{};
  SpscIndex index_{Capacity};
};

// Triple buffer: one writer publishes whole values, one reader (callers serialise readers) takes
// the newest. Neither side ever waits for the other; a value published before the reader took
// the previous one replaces it (newest wins, nothing queues).
template <typename T>
class TripleBuffer {
 public:
  // Writer side: fill back(), then publish() it.
  T& back() noexcept { return slots_[back_]; }
  void publish() noexcept {
    const std::uint8_t old = middle_.exchange(static_cast<std::uint8_t>(back_ | kFresh), std::memory_order_acq_rel);
    back_ = old & kIndex;
  }
  // Reader side: the newest published value (the previous one if nothing new; a
  // value-initialised T before the first publish).
  const T& read() noexcept {
    if (middle_.load(std::memory_order_acquire) & kFresh) {
      const std::uint8_t old = middle_.exchange(front_, std::memory_order_acq_rel);
      front_ = old & kIndex;
    }
    return slots_[front_];
  }

 private:
  static constexpr std::uint8_t kFresh = 0x4;
  static constexpr std::uint8_t kIndex = 0x3;
  std::array<T, 3> slots_{};
  std::uint8_t back_ = 0;
  std::atomic<std::uint8_t> middle_{1};
  std::uint8_t front_ = 2;
};

}  // namespace softarm::rt
