// The real-time handoffs of rt/handoff.hpp: what each returns when empty and full, order across
// the ring's wrap, newest-wins of the triple buffer, and both under two real threads (run under
// TSan in the thread build: every shared access is through the primitives' atomics).
#include "rt/handoff.hpp"

#include <gtest/gtest.h>

#include <atomic>
#include <cstdint>
#include <thread>

namespace softarm::rt {
namespace {

TEST(SpscRing, EmptyPopReturnsFalseAndLeavesTheOutputAlone) {
  SpscRing<int, 4> ring;
  int out = 7;
  EXPECT_FALSE(ring.pop(out));
  EXPECT_EQ(out, 7);
  EXPECT_EQ(ring.size(), 0u);
}

TEST(SpscRing, FullPushIsRefusedAndQueuesNothing) {
  SpscRing<int, 4> ring;
  for (int i = 0; i < 4; ++i) EXPECT_TRUE(ring.push(i)) << i;
  EXPECT_EQ(ring.size(), 4u);
  // The documented policy: a full ring refuses the item (the caller counts or retries); what is
  // queued is untouched.
  EXPECT_FALSE(ring.push(99));
  EXPECT_EQ(ring.size(), 4u);
  int out = -1;
  for (int i = 0; i < 4; ++i) {
    ASSERT_TRUE(ring.pop(out));
    EXPECT_EQ(out, i);
  }
  EXPECT_FALSE(ring.pop(out));
  // One slot freed: one push fits again.
  EXPECT_TRUE(ring.push(5));
  EXPECT_TRUE(ring.pop(out));
  EXPECT_EQ(out, 5);
}

TEST(SpscRing, KeepsOrderAcrossManyWrapArounds) {
  SpscRing<std::uint32_t, 8> ring;
  std::uint32_t next_in = 0;
  std::uint32_t next_out = 0;
  // Uneven batches and leftovers, so that head and tail cross the end of the array at every
  // offset; at most 3 + 5 items wait at once.
  for (int round = 0; round < 1000; ++round) {
    const int batch = 1 + round % 5;
    for (int i = 0; i < batch; ++i) ASSERT_TRUE(ring.push(next_in++)) << "round " << round;
    const std::size_t leave = static_cast<std::size_t>(round % 4);
    while (ring.size() > leave) {
      std::uint32_t out = 0;
      ASSERT_TRUE(ring.pop(out));
      ASSERT_EQ(out, next_out++);
    }
  }
  EXPECT_GT(next_in, 8u * 100);
}

TEST(SpscRing, ALowerLimitKeepsTheLastSlotsForHigherOnes) {
  SpscRing<int, 8> ring;
  for (int i = 0; i < 6; ++i) EXPECT_TRUE(ring.push(i, 6));
  EXPECT_FALSE(ring.push(6, 6));  // minor items stop at 6 waiting...
  EXPECT_TRUE(ring.push(7));      // ...the rest is there for the others
  EXPECT_TRUE(ring.push(8));
  EXPECT_FALSE(ring.push(9));
  EXPECT_EQ(ring.size(), 8u);
}

TEST(SpscIndex, ReleasesSlotsOnlyWhenTheConsumerSaysSo) {
  SpscIndex index(4);
  EXPECT_EQ(index.slots(), 4u);
  for (std::uint64_t i = 0; i < 4; ++i) {
    ASSERT_TRUE(index.reserve(index.slots()));
    EXPECT_EQ(index.next(), i);
    index.publish();
  }
  EXPECT_FALSE(index.reserve(index.slots()));
  EXPECT_EQ(index.published(), 4u);
  EXPECT_EQ(index.released(), 0u);
  // Read in place (positions 0..1), then hand them back: two slots free again.
  index.release(2);
  EXPECT_EQ(index.size(), 2u);
  EXPECT_TRUE(index.reserve(index.slots()));
  EXPECT_EQ(index.slot(index.next()), 0u);  // position 4 wraps to slot 0
  EXPECT_FALSE(index.reserve(2));           // two waiting: a limit of 2 is reached
}

TEST(TripleBuffer, ReadsAValueInitialisedSlotBeforeTheFirstPublish) {
  TripleBuffer<int> buffer;
  EXPECT_EQ(buffer.read(), 0);
}

TEST(TripleBuffer, NewestPublishedValueWins) {
  TripleBuffer<int> buffer;
  for (int v = 1; v <= 5; ++v) {
    buffer.back() = v;
    buffer.publish();
  }
  EXPECT_EQ(buffer.read(), 5);  // 1..4 were replaced unread
  EXPECT_EQ(buffer.read(), 5);  // nothing new: the same value again
  buffer.back() = 6;
  buffer.publish();
  EXPECT_EQ(buffer.read(), 6);
}

TEST(TripleBuffer, TheWriterNeverWritesTheSlotTheReaderHolds) {
  TripleBuffer<int> buffer;
  buffer.back() = 1;
  buffer.publish();
  const int& held = buffer.read();
  ASSERT_EQ(held, 1);
  for (int v = 2; v < 10; ++v) {
    buffer.back() = v;
    buffer.publish();
    EXPECT_EQ(held, 1) << "the writer overwrote the reader's slot at " << v;
  }
  EXPECT_EQ(buffer.read(), 9);
}

struct Item {
  std::uint64_t seq = 0;
  std::uint64_t twice = 0;
  std::uint64_t inverted = ~std::uint64_t{0};
};

bool whole(const Item& item) { return item.twice == item.seq * 2 && item.inverted == ~item.seq; }

TEST(SpscRing, TwoThreadsPassEveryItemOnceAndInOrder) {
  constexpr std::uint64_t kItems = 50000;
  SpscRing<Item, 16> ring;    // small, so that the producer finds it full often
  std::uint64_t refused = 0;  // producer-owned
  std::thread producer([&] {
    for (std::uint64_t i = 1; i <= kItems; ++i) {
      const Item item{i, i * 2, ~i};
      while (!ring.push(item)) {
        ++refused;
        std::this_thread::yield();
      }
    }
  });
  std::uint64_t received = 0;
  std::uint64_t out_of_order = 0;
  std::uint64_t torn = 0;
  Item item;
  while (received < kItems) {
    if (!ring.pop(item)) {
      std::this_thread::yield();
      continue;
    }
    ++received;
    if (item.seq != received) ++out_of_order;
    if (!whole(item)) ++torn;
  }
  producer.join();
  EXPECT_EQ(received, kItems);
  EXPECT_EQ(out_of_order, 0u);
  EXPECT_EQ(torn, 0u);
  EXPECT_FALSE(ring.pop(item));
  // Not asserted (it depends on scheduling): how often the producer found the ring full.
  RecordProperty("refused_pushes", static_cast<int>(refused));
}

TEST(TripleBuffer, TwoThreadsReaderSeesWholeValuesNeverGoingBack) {
  constexpr std::uint64_t kValues = 200000;
  TripleBuffer<Item> buffer;
  std::atomic<bool> done{false};
  std::thread writer([&] {
    for (std::uint64_t i = 1; i <= kValues; ++i) {
      buffer.back() = Item{i, i * 2, ~i};
      buffer.publish();
    }
    done.store(true, std::memory_order_release);
  });
  std::uint64_t last = 0;
  std::uint64_t went_back = 0;
  std::uint64_t torn = 0;
  std::uint64_t reads = 0;
  for (;;) {
    const bool finished = done.load(std::memory_order_acquire);
    const Item& item = buffer.read();
    ++reads;
    if (item.seq != 0 && !whole(item)) ++torn;
    if (item.seq < last) ++went_back;
    last = item.seq;
    if (finished) break;
  }
  writer.join();
  EXPECT_EQ(torn, 0u);
  EXPECT_EQ(went_back, 0u);
  // The writer had finished before the last read: that read is the newest value.
  EXPECT_EQ(last, kValues);
  EXPECT_GT(reads, 0u);
}

}  // namespace
}  // namespace softarm::rt
