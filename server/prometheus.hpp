// The Prometheus text exposition format (version 0.0.4) that /metrics answers with: one writer
// for the API's metrics (App::metrics_text) and the transport's (Hub::metrics_text).
#pragma once

#include <concepts>
#include <cstdint>
#include <string>
#include <string_view>

namespace softarm::server {

class PrometheusText {
 public:
  // Starts a metric family: its HELP and TYPE lines (type: counter, gauge or histogram).
  PrometheusText& family(std::string_view name, std::string_view type, std::string_view help);
  // One sample line: `name{labels} value`; labels are written as given (`device="tracker"`).
  PrometheusText& sample(std::string_view name, double value, std::string_view labels = {});
  template <std::integral T>
  PrometheusText& sample(std::string_view name, T value, std::string_view labels = {}) {
    start_sample(name, labels);
    out_ += std::to_string(value);
    out_ += '\n';
    return *this;
  }
  // A family with a single unlabelled sample of the same name.
  template <typename T>
  PrometheusText& metric(std::string_view name, std::string_view type, std::string_view help, T value) {
    return family(name, type, help).sample(name, value);
  }

  // A value as the format writes it: shortest round-trip decimal, NaN, +Inf, -Inf.
  static std::string number(double value);

  const std::string& text() const noexcept { return out_; }
  std::string take() noexcept { return std::move(out_); }

 private:
  void start_sample(std::string_view name, std::string_view labels);
  std::string out_;
};

}  // namespace softarm::server
