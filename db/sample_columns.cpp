#include "db/sample_columns.hpp"

#include <charconv>
#include <cmath>
#include <cstring>
#include <ios>
#include <stdexcept>

namespace softarm::db {
namespace {

// Large enough that the stream sees few, big writes; small enough to stay in L2.
constexpr std::size_t kBufferBytes = std::size_t{1} << 20;
// A shortest double is at most 24 characters ("-2.2250738585072014e-308"); a row has at most
// 10 + 9 * kMaxFmas + 3 fields, so 32 bytes a field bounds any row.
constexpr std::size_t kFieldBytes = 32;
constexpr std::size_t kMaxRowBytes = kFieldBytes * (10 + 9 * control::kMaxFmas + 3);

void check_fmas(int fmas) {
  if (fmas < 1 || fmas > control::kMaxFmas) {
    throw std::invalid_argument("sample columns: fmas must be 1.." + std::to_string(control::kMaxFmas) + ", got " +
                                std::to_string(fmas));
  }
}

}  // namespace

std::vector<std::string> sample_columns(int fmas, bool true_tip) {
  check_fmas(fmas);
  std::vector<std::string> columns = {"seq",     "t_s",     "mode",       "estimator",  "tip_x_m",
                                      "tip_y_m", "tip_z_m", "target_x_m", "target_y_m", "target_z_m"};
  for (int j = 1; j <= fmas; ++j) {
    const std::string n = std::to_string(j);
    columns.push_back("theta" + n + "_rad");
    columns.push_back("phi" + n + "_rad");
    columns.push_back("theta_hat" + n + "_rad");
    columns.push_back("phi_hat" + n + "_rad");
    columns.push_back("u" + n);
    columns.push_back("delta_hat" + n);
    for (int k = 1; k <= control::kChambers; ++k) {
      columns.push_back("p" + n + std::to_string(k) + "_kpa");
    }
  }
  if (true_tip) {
    columns.insert(columns.end(), {"true_tip_x_m", "true_tip_y_m", "true_tip_z_m"});
  }
  return columns;
}

CsvWriter::CsvWriter(std::ostream& out, int fmas, bool true_tip) : out_(out), fmas_(fmas), true_tip_(true_tip) {
  check_fmas(fmas);
  buffer_ = std::make_unique_for_overwrite<char[]>(kBufferBytes);
}

CsvWriter::~CsvWriter() {
  try {
    write_buffer();
    out_.flush();
  } catch (...) {
    // A destructor must not throw; callers who care call flush() first.
  }
}

void CsvWriter::header() {
  bool first = true;
  for (const std::string& name : sample_columns(fmas_, true_tip_)) {
    ensure_room(name.size() + 2);
    if (!first) put(',');
    first = false;
    std::memcpy(buffer_.get() + used_, name.data(), name.size());
    used_ += name.size();
  }
  ensure_room(1);
  put('\n');
}

void CsvWriter::row(const control::Sample& s) {
  ensure_room(kMaxRowBytes);
  put(s.seq);
  put(',');
  put(s.t_s);
  put(',');
  put(control::to_string(s.mode));
  put(',');
  put(control::to_string(s.estimator));
  for (int i = 0; i < 3; ++i) {
    put(',');
    put(s.tip_m[i]);
  }
  for (int i = 0; i < 3; ++i) {
    put(',');
    put(s.target_m[i]);
  }
  for (int j = 0; j < fmas_; ++j) {
    const control::FmaEstimate& e = s.fma[static_cast<std::size_t>(j)];
    const control::FmaCommand& c = s.command[static_cast<std::size_t>(j)];
    for (const double v : {e.theta_rad, e.phi_rad, e.theta_hat_rad, e.phi_hat_rad, c.u, e.delta_hat}) {
      put(',');
      put(v);
    }
    for (const double p : c.pressure_kpa) {
      put(',');
      put(p);
    }
  }
  if (true_tip_) {
    for (int i = 0; i < 3; ++i) {
      put(',');
      if (s.has_true_tip) put(s.true_tip_m[i]);
    }
  }
  put('\n');
  ++rows_;
}

void CsvWriter::flush() {
  write_buffer();
  out_.flush();
  if (!out_) throw std::ios_base::failure("CSV: writing the stream failed");
}

void CsvWriter::write_buffer() {
  if (used_ == 0) return;
  out_.write(buffer_.get(), static_cast<std::streamsize>(used_));
  used_ = 0;
}

void CsvWriter::ensure_room(std::size_t bytes) {
  if (kBufferBytes - used_ < bytes) write_buffer();
}

void CsvWriter::put(const char* text) noexcept {
  const std::size_t n = std::strlen(text);
  std::memcpy(buffer_.get() + used_, text, n);
  used_ += n;
}

void CsvWriter::put(double value) noexcept {
  // to_chars writes "-nan" for some NaNs; readers (pandas, numpy, from_chars) all take "nan".
  if (std::isnan(value)) {
    put("nan");
    return;
  }
  char* const begin = buffer_.get() + used_;
  const auto result = std::to_chars(begin, begin + kFieldBytes, value);
  used_ += static_cast<std::size_t>(result.ptr - begin);
}

void CsvWriter::put(std::int64_t value) noexcept {
  char* const begin = buffer_.get() + used_;
  const auto result = std::to_chars(begin, begin + kFieldBytes, value);
  used_ += static_cast<std::size_t>(result.ptr - begin);
}

}  // namespace softarm::db
