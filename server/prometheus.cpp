#include "server/prometheus.hpp"

#include <charconv>
#include <cmath>

namespace softarm::server {

PrometheusText& PrometheusText::family(std::string_view name, std::string_view type, std::string_view help) {
  out_.append("# HELP ").append(name).append(" ").append(help).append("\n");
  out_.append("# TYPE ").append(name).append(" ").append(type).append("\n");
  return *this;
}

void PrometheusText::start_sample(std::string_view name, std::string_view labels) {
  out_.append(name);
  if (!labels.empty()) out_.append("{").append(labels).append("}");
  out_ += ' ';
}

std::string PrometheusText::number(double value) {
  if (std::isnan(value)) return "NaN";
  if (std::isinf(value)) return value > 0 ? "+Inf" : "-Inf";
  char buf[32];
  const auto [end, ec] = std::to_chars(buf, buf + sizeof buf, value);
  return std::string(buf, ec == std::errc() ? end : buf);
}

PrometheusText& PrometheusText::sample(std::string_view name, double value, std::string_view labels) {
  start_sample(name, labels);
  out_ += number(value);
  out_ += '\n';
  return *this;
}

}  // namespace softarm::server
