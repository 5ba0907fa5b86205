// The baseline of SPEC §9's loop budget: a bare 1 kHz sleep_until loop on an absolute deadline,
// doing nothing else. Its timing error, |measured period - 1 ms|, is what the control loop is
// compared with in the same run.
#pragma once

#include <algorithm>
#include <chrono>
#include <cmath>
#include <thread>

namespace softarm::bench {

struct Jitter {
  double sum = 0, square = 0, max = 0;
  long n = 0;
  void add(double j) {
    sum += j;
    square += j * j;
    max = std::max(max, j);
    ++n;
  }
  double mean_s() const { return n ? sum / static_cast<double>(n) : 0.0; }
  double rms_s() const { return n ? std::sqrt(square / static_cast<double>(n)) : 0.0; }
};

// Runs the bare loop for `run` of wall time, adding every period's timing error to `jitter`.
inline void bare_sleep_until_loop(std::chrono::steady_clock::duration run, Jitter& jitter) {
  using Clock = std::chrono::steady_clock;
  const auto period = std::chrono::microseconds(1000);
  auto deadline = Clock::now();
  auto last = deadline;
  const auto end = deadline + run;
  while (Clock::now() < end) {
    deadline += period;
    std::this_thread::sleep_until(deadline);
    const auto now = Clock::now();
    jitter.add(std::abs(std::chrono::duration<double>(now - last).count() - 0.001));
    last = now;
  }
}

}  // namespace softarm::bench
