#include "db/sample_columns.hpp"

#include <gtest/gtest.h>

#include <charconv>
#include <cmath>
#include <limits>
#include <sstream>
#include <string>
#include <vector>

namespace softarm::db {
namespace {

std::vector<std::string> split(const std::string& line, char sep = ',') {
  std::vector<std::string> out;
  std::string field;
  std::istringstream in(line);
  while (std::getline(in, field, sep)) out.push_back(field);
  if (!line.empty() && line.back() == sep) out.emplace_back();
  return out;
}

std::vector<std::string> lines(const std::string& text) {
  std::vector<std::string> out;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) out.push_back(line);
  return out;
}

double parse(const std::string& field) {
  double v = 0.0;
  const auto r = std::from_chars(field.data(), field.data() + field.size(), v);
  EXPECT_EQ(r.ec, std::errc{}) << field;
  EXPECT_EQ(r.ptr, field.data() + field.size()) << field;
  return v;
}

// Awkward values on purpose: no short decimal form, tiny, huge, negative zero.
control::Sample awkward_sample(int fmas) {
  control::Sample s;
  s.seq = 123456789012;
  s.t_s = 0.1 + 0.2;
  s.mode = control::Mode::kRunning;
  s.estimator = control::EstimatorKind::kRbfnn;
  s.tip_m = {1.0 / 3.0, -2.0 / 7.0, 1e-300};
  s.target_m = {0.5, std::numeric_limits<double>::max(), -0.0};
  s.fmas = fmas;
  for (int j = 0; j < fmas; ++j) {
    auto& e = s.fma[static_cast<std::size_t>(j)];
    auto& c = s.command[static_cast<std::size_t>(j)];
    const double b = 10.0 * (j + 1);
    e.theta_rad = b + std::sqrt(2.0);
    e.phi_rad = b + std::sqrt(3.0);
    e.theta_hat_rad = b + std::acos(-1.0);
    e.phi_hat_rad = b + std::exp(1.0);
    c.u = b + 1e-17;
    e.delta_hat = -b / 3.0;
    c.pressure_kpa = {b + 0.1, b + 0.2, b + 0.3};
  }
  s.has_true_tip = true;
  s.true_tip_m = {std::nextafter(1.0, 2.0), std::numeric_limits<double>::denorm_min(), -123.456};
  return s;
}

TEST(SampleColumns, OneFmaIsSpecOrder) {
  const std::vector<std::string> expected = {"seq",        "t_s",      "mode",           "estimator",    "tip_x_m",
                                             "tip_y_m",    "tip_z_m",  "target_x_m",     "target_y_m",   "target_z_m",
                                             "theta1_rad", "phi1_rad", "theta_hat1_rad", "phi_hat1_rad", "u1",
                                             "delta_hat1", "p11_kpa",  "p12_kpa",        "p13_kpa"};
  EXPECT_EQ(sample_columns(1, false), expected);
}

TEST(SampleColumns, TwoFmasWithTrueTip) {
  const std::vector<std::string> cols = sample_columns(2, true);
  ASSERT_EQ(cols.size(), 10u + 2u * 9u + 3u);
  EXPECT_EQ(cols[19], "theta2_rad");
  EXPECT_EQ(cols[23], "u2");
  EXPECT_EQ(cols[24], "delta_hat2");
  EXPECT_EQ(cols[25], "p21_kpa");
  EXPECT_EQ(cols[27], "p23_kpa");
  EXPECT_EQ(cols[28], "true_tip_x_m");
  EXPECT_EQ(cols[30], "true_tip_z_m");
  EXPECT_EQ(sample_columns(2, false).size(), 28u);
  EXPECT_EQ(sample_columns(1, true).back(), "true_tip_z_m");
}

TEST(SampleColumns, RejectsFmaCountOutOfRange) {
  EXPECT_THROW(sample_columns(0, false), std::invalid_argument);
  EXPECT_THROW(sample_columns(control::kMaxFmas + 1, false), std::invalid_argument);
  std::ostringstream out;
  EXPECT_THROW(CsvWriter(out, 3, false), std::invalid_argument);
}

TEST(CsvWriter, HeaderMatchesColumns) {
  for (int fmas = 1; fmas <= 2; ++fmas) {
    for (bool true_tip : {false, true}) {
      std::ostringstream out;
      {
        CsvWriter w(out, fmas, true_tip);
        w.header();
      }
      const auto ls = lines(out.str());
      ASSERT_EQ(ls.size(), 1u);
      EXPECT_EQ(split(ls[0]), sample_columns(fmas, true_tip));
    }
  }
}

TEST(CsvWriter, RowRoundTripsExactly) {
  for (int fmas = 1; fmas <= 2; ++fmas) {
    const control::Sample s = awkward_sample(fmas);
    std::ostringstream out;
    CsvWriter w(out, fmas, true);
    w.header();
    w.row(s);
    w.flush();
    const auto ls = lines(out.str());
    ASSERT_EQ(ls.size(), 2u);
    const auto f = split(ls[1]);
    ASSERT_EQ(f.size(), sample_columns(fmas, true).size());

    EXPECT_EQ(f[0], "123456789012");
    EXPECT_EQ(parse(f[1]), s.t_s);
    EXPECT_EQ(f[2], "running");
    EXPECT_EQ(f[3], "rbfnn");
    for (int i = 0; i < 3; ++i) {
      EXPECT_EQ(parse(f[4 + i]), s.tip_m[i]);
      EXPECT_EQ(parse(f[7 + i]), s.target_m[i]);
      EXPECT_EQ(parse(f[10 + 9 * fmas + i]), s.true_tip_m[i]);
    }
    EXPECT_TRUE(std::signbit(parse(f[9]))) << "negative zero keeps its sign";
    for (int j = 0; j < fmas; ++j) {
      const auto& e = s.fma[static_cast<std::size_t>(j)];
      const auto& c = s.command[static_cast<std::size_t>(j)];
      const std::size_t b = 10 + 9 * static_cast<std::size_t>(j);
      EXPECT_EQ(parse(f[b + 0]), e.theta_rad);
      EXPECT_EQ(parse(f[b + 1]), e.phi_rad);
      EXPECT_EQ(parse(f[b + 2]), e.theta_hat_rad);
      EXPECT_EQ(parse(f[b + 3]), e.phi_hat_rad);
      EXPECT_EQ(parse(f[b + 4]), c.u);
      EXPECT_EQ(parse(f[b + 5]), e.delta_hat);
      for (std::size_t k = 0; k < 3; ++k) EXPECT_EQ(parse(f[b + 6 + k]), c.pressure_kpa[k]);
    }
  }
}

TEST(CsvWriter, NanAndMissingTrueTip) {
  control::Sample s;
  s.tip_m.x() = std::numeric_limits<double>::quiet_NaN();
  s.tip_m.y() = -std::numeric_limits<double>::quiet_NaN();
  s.has_true_tip = false;
  std::ostringstream out;
  CsvWriter w(out, 1, true);
  w.row(s);
  w.flush();
  const auto f = split(lines(out.str()).at(0));
  ASSERT_EQ(f.size(), sample_columns(1, true).size());
  EXPECT_EQ(f[2], "idle");
  EXPECT_EQ(f[3], "integral");
  EXPECT_EQ(f[4], "nan");
  EXPECT_EQ(f[5], "nan");
  EXPECT_EQ(f[6], "0");
  EXPECT_EQ(f[19], "");
  EXPECT_EQ(f[21], "");
}

TEST(CsvWriter, CountsRowsAcrossBufferFlushes) {
  // Enough rows to pass the internal buffer several times.
  constexpr int kRows = 50000;
  std::ostringstream out;
  CsvWriter w(out, 2, true);
  w.header();
  control::Sample s = awkward_sample(2);
  for (int i = 0; i < kRows; ++i) {
    s.seq = i;
    s.t_s = i * 1e-3;
    w.row(s);
  }
  w.flush();
  EXPECT_EQ(w.rows(), kRows);
  const auto ls = lines(out.str());
  ASSERT_EQ(ls.size(), static_cast<std::size_t>(kRows) + 1);
  const std::size_t width = sample_columns(2, true).size();
  for (int i = 0; i < kRows; i += 997) {
    const auto f = split(ls[static_cast<std::size_t>(i) + 1]);
    ASSERT_EQ(f.size(), width) << "row " << i;
    EXPECT_EQ(f[0], std::to_string(i));
    EXPECT_EQ(parse(f[1]), i * 1e-3);
  }
  EXPECT_EQ(split(ls.back())[0], std::to_string(kRows - 1));
}

TEST(CsvWriter, FlushReportsStreamFailure) {
  std::ostringstream out;
  out.setstate(std::ios::badbit);
  CsvWriter w(out, 1, false);
  w.row(control::Sample{});
  EXPECT_THROW(w.flush(), std::ios_base::failure);
}

}  // namespace
}  // namespace softarm::db
