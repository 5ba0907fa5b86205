// The /metrics text writer, and the rule every family it writes keeps: HELP and TYPE first, then
// its samples, each family once.
#include "server/prometheus.hpp"

#include <gtest/gtest.h>

#include <limits>
#include <map>
#include <set>
#include <sstream>

#include "tests/server/prometheus_check.hpp"

namespace softarm::server {
namespace {

TEST(PrometheusText, WritesFamiliesSamplesAndLabels) {
  PrometheusText out;
  out.family("x_total", "counter", "Things.").sample("x_total", std::uint64_t{3}, "device=\"a\"").sample("x_total", 4);
  out.metric("y_seconds", "gauge", "A time.", 0.25);
  EXPECT_EQ(out.text(),
            "# HELP x_total Things.\n# TYPE x_total counter\nx_total{device=\"a\"} 3\nx_total 4\n"
            "# HELP y_seconds A time.\n# TYPE y_seconds gauge\ny_seconds 0.25\n");
}

TEST(PrometheusText, NumbersRoundTripAndNameTheSpecialValues) {
  EXPECT_EQ(PrometheusText::number(0.001), "0.001");
  EXPECT_EQ(PrometheusText::number(1e-5), "1e-05");
  EXPECT_EQ(PrometheusText::number(0.1 + 0.2), "0.30000000000000004");
  EXPECT_EQ(PrometheusText::number(std::numeric_limits<double>::infinity()), "+Inf");
  EXPECT_EQ(PrometheusText::number(-std::numeric_limits<double>::infinity()), "-Inf");
  EXPECT_EQ(PrometheusText::number(std::numeric_limits<double>::quiet_NaN()), "NaN");
}

TEST(PrometheusText, TheCheckerRefusesWhatTheFormatForbids) {
  EXPECT_EQ(prometheus_problems("# HELP a A.\n# TYPE a gauge\na 1\n"), "");
  EXPECT_NE(prometheus_problems("a 1\n"), "") << "a sample without its family";
  EXPECT_NE(prometheus_problems("# HELP a A.\n# TYPE a gauge\na 1\n# HELP a A.\n# TYPE a gauge\na 2\n"), "")
      << "a family twice";
  EXPECT_NE(prometheus_problems("# HELP a A.\n# TYPE a gauge\na one\n"), "") << "not a number";
}

}  // namespace
}  // namespace softarm::server
