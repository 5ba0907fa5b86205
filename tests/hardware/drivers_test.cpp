// The pieces every driver shares (hardware/drivers.hpp): the reconnect backoff and the stop
// signal its waits sleep on.
#include "hardware/drivers.hpp"

#include <gtest/gtest.h>

#include <thread>

namespace softarm::hardware {
namespace {

using std::chrono::milliseconds;

TEST(Backoff, DoublesUpToItsMaximumAndStartsAgainAfterAWorkingLink) {
  Backoff backoff(milliseconds(50), milliseconds(300));
  EXPECT_EQ(backoff.next(), milliseconds(50));
  EXPECT_EQ(backoff.next(), milliseconds(100));
  EXPECT_EQ(backoff.next(), milliseconds(200));
  EXPECT_EQ(backoff.next(), milliseconds(300));
  EXPECT_EQ(backoff.next(), milliseconds(300));
  backoff.reset();
  EXPECT_EQ(backoff.next(), milliseconds(50));
}

TEST(Backoff, ValidNeedsAPositiveMinimumNotAboveTheMaximum) {
  EXPECT_TRUE(Backoff::valid(milliseconds(1), milliseconds(1)));
  EXPECT_FALSE(Backoff::valid(milliseconds(0), milliseconds(10)));
  EXPECT_FALSE(Backoff::valid(milliseconds(20), milliseconds(10)));
}

TEST(StopSignal, ARequestWakesASleeperBeforeItsDeadline) {
  StopSignal stop;
  const auto start = SteadyClock::now();
  std::thread waker([&] {
    std::this_thread::sleep_for(milliseconds(20));
    stop.request();
  });
  EXPECT_FALSE(stop.sleep_for(std::chrono::seconds(30)));
  waker.join();
  EXPECT_LT(SteadyClock::now() - start, std::chrono::seconds(10));
  EXPECT_TRUE(stop.requested());
  stop.reset();
  EXPECT_TRUE(stop.sleep_for(milliseconds(1)));
}

}  // namespace
}  // namespace softarm::hardware
