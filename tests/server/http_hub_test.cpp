// The transport's plain parts, alone: the operator lease and the connection limits.
#include "server/http_hub.hpp"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <string>
#include <vector>

namespace softarm::server {
namespace {

using ::testing::ElementsAre;
using ::testing::IsEmpty;

TEST(Lease, OneHolderAtATimeWithAKeyForItsHttpRequests) {
  Lease lease;
  EXPECT_FALSE(lease.holder());
  EXPECT_FALSE(lease.blocker(std::nullopt));

  const Lease::Outcome first = lease.acquire(1, "client-1");
  EXPECT_TRUE(first.granted);
  EXPECT_TRUE(first.changed);
  EXPECT_EQ(first.holder, "client-1");
  EXPECT_EQ(first.key.size(), 32u);
  EXPECT_EQ(lease.holder(), "client-1");

  // Asking again keeps the key and tells nobody.
  const Lease::Outcome again = lease.acquire(1, "client-1");
  EXPECT_TRUE(again.granted);
  EXPECT_FALSE(again.changed);
  EXPECT_EQ(again.key, first.key);

  const Lease::Outcome other = lease.acquire(2, "client-2");
  EXPECT_FALSE(other.granted);
  EXPECT_EQ(other.holder, "client-1");
  EXPECT_TRUE(other.key.empty());

  EXPECT_FALSE(lease.blocker(1));                      // the holder itself
  EXPECT_EQ(lease.blocker(2), "client-1");             // another client
  EXPECT_EQ(lease.blocker(std::nullopt), "client-1");  // HTTP without the key
  EXPECT_FALSE(lease.blocker(std::nullopt, first.key));
  EXPECT_EQ(lease.blocker(std::nullopt, first.key.substr(0, 31)), "client-1");
  EXPECT_EQ(lease.blocker(std::nullopt, first.key + "0"), "client-1");
  EXPECT_EQ(lease.blocker(std::nullopt, std::string(32, '0')), "client-1");

  EXPECT_FALSE(lease.release(2));
  EXPECT_TRUE(lease.release(1));
  EXPECT_FALSE(lease.release(1));
  EXPECT_FALSE(lease.blocker(std::nullopt, first.key));
  // A new holder gets a new key; the old one opens nothing.
  const Lease::Outcome second = lease.acquire(2, "client-2");
  EXPECT_TRUE(second.changed);
  EXPECT_NE(second.key, first.key);
  EXPECT_EQ(lease.blocker(std::nullopt, first.key), "client-2");
}

ConnectionLimitOptions limits(std::size_t total, std::size_t per_peer, std::size_t idle, std::size_t idle_per_peer) {
  ConnectionLimitOptions o;
  o.max_connections = total;
  o.max_per_peer = per_peer;
  o.max_idle = idle;
  o.max_idle_per_peer = idle_per_peer;
  return o;
}

TEST(ConnectionLimits, IdleSocketsMakeRoomOldestFirst) {
  ConnectionLimits c(limits(100, 100, 100, 3));
  for (ConnectionLimits::Id id = 1; id <= 3; ++id) {
    const auto a = c.admit(id, "10.0.0.1");
    EXPECT_TRUE(a.admitted);
    EXPECT_THAT(a.evicted, IsEmpty());
  }
  // A fourth idle socket from the same peer: the oldest idle one goes, never the newcomer.
  const auto fourth = c.admit(4, "10.0.0.1");
  EXPECT_TRUE(fourth.admitted);
  EXPECT_THAT(fourth.evicted, ElementsAre(1u));
  EXPECT_FALSE(c.busy(1));  // evicted: its late request head finds it gone
  // A connection that sent its head is not idle: it is never evicted, and frees an idle place.
  EXPECT_TRUE(c.busy(2));
  EXPECT_THAT(c.admit(5, "10.0.0.1").evicted, IsEmpty());
  EXPECT_THAT(c.admit(6, "10.0.0.1").evicted, ElementsAre(3u));
  // Another peer has its own idle budget.
  EXPECT_THAT(c.admit(7, "10.0.0.2").evicted, IsEmpty());
  EXPECT_EQ(c.count_of("10.0.0.1"), 4u);  // 2 (busy), 4, 5, 6
  EXPECT_EQ(c.idle_count(), 4u);
  EXPECT_EQ(c.evicted_total(), 2u);
}

TEST(ConnectionLimits, KeepAliveRejoinsTheIdleQueueAsItsNewest) {
  ConnectionLimits c(limits(100, 100, 100, 2));
  c.admit(1, "p");
  c.admit(2, "p");
  ASSERT_TRUE(c.busy(1));
  EXPECT_THAT(c.idle(1), IsEmpty());  // 2 is now the oldest idle one
  EXPECT_THAT(c.admit(3, "p").evicted, ElementsAre(2u));
  EXPECT_THAT(c.admit(4, "p").evicted, ElementsAre(1u));
}

TEST(ConnectionLimits, AFullServerEvictsIdleOrRefusesWhenAllAreBusy) {
  ConnectionLimits c(limits(4, 4, 4, 4));
  for (ConnectionLimits::Id id = 1; id <= 4; ++id) ASSERT_TRUE(c.admit(id, "p").admitted);
  ASSERT_TRUE(c.busy(1));
  ASSERT_TRUE(c.busy(2));
  // Full: the oldest idle (3) makes room.
  const auto a = c.admit(5, "q");
  EXPECT_TRUE(a.admitted);
  EXPECT_THAT(a.evicted, ElementsAre(3u));
  EXPECT_EQ(c.size(), 4u);
  ASSERT_TRUE(c.busy(4));
  ASSERT_TRUE(c.busy(5));
  // Every slot busy: the newcomer is refused and nothing else is touched.
  const auto refused = c.admit(6, "q");
  EXPECT_FALSE(refused.admitted);
  EXPECT_THAT(refused.evicted, IsEmpty());
  EXPECT_EQ(c.refused_total(), 1u);
  c.remove(1);
  EXPECT_TRUE(c.admit(7, "q").admitted);
  EXPECT_EQ(c.size(), 4u);
}

TEST(ConnectionLimits, PerPeerLimitEvictsThatPeersIdleSocketsOnly) {
  ConnectionLimits c(limits(100, 3, 100, 100));
  ASSERT_TRUE(c.admit(1, "other").admitted);  // older than every "p" socket, and idle
  ASSERT_TRUE(c.admit(2, "p").admitted);
  ASSERT_TRUE(c.admit(3, "p").admitted);
  ASSERT_TRUE(c.admit(4, "p").admitted);
  ASSERT_TRUE(c.busy(2));
  const auto a = c.admit(5, "p");
  EXPECT_TRUE(a.admitted);
  EXPECT_THAT(a.evicted, ElementsAre(3u));  // p's oldest idle socket, not "other"'s
  ASSERT_TRUE(c.busy(4));
  ASSERT_TRUE(c.busy(5));
  EXPECT_FALSE(c.admit(6, "p").admitted);  // p: three busy connections
  EXPECT_TRUE(c.admit(7, "other").admitted);
}

TEST(ConnectionLimits, IdleSocketsNeverTakeTheReservedSlots) {
  // 8 slots, at most 5 idle: 3 are always there for connections that send a request.
  ConnectionLimits c(limits(8, 8, 5, 8));
  std::vector<ConnectionLimits::Id> evicted;
  for (ConnectionLimits::Id id = 1; id <= 50; ++id) {
    const auto a = c.admit(id, "attacker");
    ASSERT_TRUE(a.admitted);
    evicted.insert(evicted.end(), a.evicted.begin(), a.evicted.end());
    EXPECT_LE(c.idle_count(), 5u);
  }
  EXPECT_EQ(evicted.size(), 45u);
  EXPECT_TRUE(std::is_sorted(evicted.begin(), evicted.end()));  // oldest first
  // Requests that arrive at once all get in and stay, idle sockets or not.
  for (ConnectionLimits::Id id = 100; id < 103; ++id) {
    ASSERT_TRUE(c.admit(id, "attacker").admitted);
    ASSERT_TRUE(c.busy(id));
  }
  for (ConnectionLimits::Id id = 200; id < 300; ++id) ASSERT_TRUE(c.admit(id, "attacker").admitted);
  for (ConnectionLimits::Id id = 100; id < 103; ++id) EXPECT_TRUE(c.busy(id));
  EXPECT_EQ(c.size(), 8u);
}

}  // namespace
}  // namespace softarm::server
