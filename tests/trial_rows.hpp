// Trial rows for benchmarks and tests: a plausible fma-2 sample, a trial of them in a database, and
// a stream buffer that counts an export's bytes.
#pragma once

#include <cmath>
#include <cstdint>
#include <streambuf>
#include <vector>

#include "db/database.hpp"

namespace softarm::bench {

// A plausible mid-trial sample of fma-2 with a true tip (the widest row).
inline control::Sample make_sample(std::int64_t seq) {
  control::Sample s;
  const double t = 0.001 * static_cast<double>(seq);
  s.seq = seq;
  s.t_s = t;
  s.mode = control::Mode::kRunning;
  s.tip_m = {0.012 * std::sin(t), 0.0374 + 1e-4 * std::cos(t), 0.006 * std::sin(0.5 * t)};
  s.target_m = {0.0120725, 0.0374442, 0.00601095};
  s.fmas = 2;
  for (std::size_t j = 0; j < 2; ++j) {
    const double b = 0.1 * static_cast<double>(j + 1);
    s.fma[j] = {b + 0.3 * std::sin(t), b + 0.7 * std::cos(t), 0.0, b + 0.31, b + 0.69, 3.3 * std::sin(2.0 * t)};
    s.command[j].u = 80.0 + 20.0 * std::sin(t + b);
    s.command[j].pressure_kpa = {60.0 + std::sin(t), 40.0 + std::cos(t), 0.0};
  }
  s.has_true_tip = true;
  s.true_tip_m = s.tip_m + control::Vec3(1e-5, -2e-5, 3e-5);
  return s;
}

inline db::TrialInfo info() {
  db::TrialInfo i;
  i.name = "bench";
  i.preset = "fma-2";
  i.fmas = 2;
  i.true_tip = true;
  return i;
}

// A trial of `rows` samples, stored in transactions of 10 000.
inline std::int64_t stored_trial(db::Database& database, std::int64_t rows) {
  const std::int64_t trial = database.create_trial(info());
  std::vector<control::Sample> batch;
  for (std::int64_t seq = 0; seq < rows; ++seq) {
    batch.push_back(make_sample(seq));
    if (batch.size() == 10000 || seq + 1 == rows) {
      database.insert_samples(trial, batch);
      batch.clear();
    }
  }
  return trial;
}

// Counts the bytes of an export and throws them away.
class NullBuffer : public std::streambuf {
 public:
  std::int64_t bytes = 0;

 protected:
  std::streamsize xsputn(const char*, std::streamsize n) override {
    bytes += n;
    return n;
  }
  int_type overflow(int_type c) override {
    ++bytes;
    return c;
  }
};

}  // namespace softarm::bench
