// The sample columns of SPEC §6 (the CSV header of a trial and of `softarm simulate`, and the
// names the DB uses) and a fast CSV writer for control::Sample rows.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <ostream>
#include <string>
#include <vector>

#include "control/types.hpp"

namespace softarm::db {

// seq, t_s, mode, estimator, tip_{x,y,z}_m, target_{x,y,z}_m, then per FMA j = 1..fmas:
// theta{j}_rad, phi{j}_rad, theta_hat{j}_rad, phi_hat{j}_rad, u{j}, delta_hat{j},
// p{j}1_kpa, p{j}2_kpa, p{j}3_kpa, then (true_tip) true_tip_{x,y,z}_m.
// Throws std::invalid_argument unless 1 <= fmas <= control::kMaxFmas.
std::vector<std::string> sample_columns(int fmas, bool true_tip);

// Writes samples as CSV with the columns above. Numbers use std::to_chars' shortest form, which
// parses back to the same double; NaN is written "nan", a missing true tip as empty fields.
// p{j}k_kpa are the *commanded* chamber pressures (Sample::command), not the read-back.
// Rows collect in an internal buffer written to the stream in large chunks: call flush() (or
// destroy the writer) before reading the stream. Not thread-safe; one writer per stream.
class CsvWriter {
 public:
  CsvWriter(std::ostream& out, int fmas, bool true_tip);
  CsvWriter(const CsvWriter&) = delete;
  CsvWriter& operator=(const CsvWriter&) = delete;
  ~CsvWriter();  // flushes; a stream error at that point is lost, call flush() to see it

  void header();
  void row(const control::Sample& s);
  // Hands the buffer to the stream and flushes it; throws std::ios_base::failure if the stream
  // is bad afterwards.
  void flush();

  std::int64_t rows() const noexcept { return rows_; }
  int fmas() const noexcept { return fmas_; }
  bool true_tip() const noexcept { return true_tip_; }

 private:
  void write_buffer();
  void ensure_room(std::size_t bytes);
  void put(char c) noexcept { buffer_[used_++] = c; }
  void put(const char* text) noexcept;
  void put(double value) noexcept;
  void put(std::int64_t value) noexcept;

  std::ostream& out_;
  int fmas_;
  bool true_tip_;
  std::unique_ptr<char[]> buffer_;
  std::size_t used_ = 0;
  std::int64_t rows_ = 0;
};

}  // namespace softarm::db
