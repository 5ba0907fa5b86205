#include "server/json_out.hpp"

#include <algorithm>
#include <cmath>
#include <iomanip>
#include <sstream>

namespace softarm::server {
namespace {

constexpr const char* kAxisNames[] = {"x", "y", "z"};

std::string short_number(double v) {
  if (std::isnan(v)) return "-";
  std::ostringstream s;
  s << std::setprecision(4) << v;
  return s.str();
}

}  // namespace

Json number_or_null(double v) { return std::isfinite(v) ? Json(v) : Json(nullptr); }

Json gain_names_json() {
  Json names = Json::array();
  for (const control::GainField& field : control::kGainFields) names.push_back(std::string(field.name));
  return names;
}

Json gains_to_json(const control::Gains& gains) {
  Json j = Json::object();
  for (const control::GainField& field : control::kGainFields)
    j[std::string(field.name)] = number_or_null(gains.*field.member);
  return j;
}

Json stability_report_to_json(const control::StabilityReport& report) {
  Json j = Json::object();
  j["ok"] = report.ok;
  j["alpha_interval_exists"] = report.alpha_interval_exists;
  j["alpha_min"] = number_or_null(report.alpha_min);
  j["alpha_max"] = number_or_null(report.alpha_max);
  Json list = Json::array();
  for (const control::Inequality& q : report.inequalities) {
    Json e = Json::object();
    e["id"] = q.id;
    e["expression"] = q.expression;
    e["lhs"] = number_or_null(q.lhs);
    e["rhs"] = number_or_null(q.rhs);
    e["margin"] = number_or_null(q.margin);
    e["holds"] = q.holds;
    e["gating"] = q.gating;
    e["note"] = q.note;
    list.push_back(std::move(e));
  }
  j["inequalities"] = std::move(list);
  return j;
}

std::string stability_report_json(const control::StabilityReport& report) {
  return stability_report_to_json(report).dump();
}

Json check_gains_to_json(const control::Preset& preset, const control::Gains& gains,
                         const control::StabilityReport& report) {
  // What was checked comes first, so the line stands on its own in a log.
  Json out = Json::object();
  out["preset"] = preset.name;
  out["gains"] = gains_to_json(gains);
  out["model"] = {{"n", preset.model.n},
                  {"k", number_or_null(preset.model.k)},
                  {"r", number_or_null(preset.model.r)},
                  {"mass_kg", number_or_null(preset.model.mass_kg)}};
  out["sigma_min"] = number_or_null(preset.sigma_min);
  out["sigma_dot_max"] = number_or_null(preset.sigma_dot_max);
  const Json report_json = stability_report_to_json(report);
  for (const auto& item : report_json.items()) out[item.key()] = item.value();
  return out;
}

std::string stability_report_table(const control::StabilityReport& report) {
  std::size_t id_width = 2;
  for (const control::Inequality& q : report.inequalities) id_width = std::max(id_width, q.id.size());
  std::ostringstream s;
  s << std::left << std::setw(static_cast<int>(id_width)) << "id"
    << "  holds  gating  " << std::setw(10) << "lhs"
    << "  " << std::setw(10) << "rhs"
    << "  " << std::setw(10) << "margin"
    << "  expression\n";
  for (const control::Inequality& q : report.inequalities) {
    s << std::setw(static_cast<int>(id_width)) << q.id << "  " << std::setw(5)
      << (q.holds    ? "yes"
          : q.gating ? "NO"
                     : "no")
      << "  " << std::setw(6) << (q.gating ? "yes" : "no") << "  " << std::setw(10) << short_number(q.lhs) << "  "
      << std::setw(10) << short_number(q.rhs) << "  " << std::setw(10) << short_number(q.margin) << "  " << q.expression
      << '\n';
    if (!q.note.empty())
      s << std::setw(static_cast<int>(id_width)) << ""
        << "  " << q.note << '\n';
  }
  if (report.alpha_interval_exists) {
    s << "admissible alpha: (" << short_number(report.alpha_min) << ", " << short_number(report.alpha_max) << ")\n";
  } else {
    s << "admissible alpha: none (km R <= 1/3)\n";
  }
  if (report.ok) {
    s << "result: ok, every gating condition holds\n";
  } else {
    s << "result: FAILED:";
    for (const control::Inequality& q : report.inequalities) {
      if (q.gating && !q.holds) s << ' ' << q.id;
    }
    s << '\n';
  }
  return s.str();
}

Json axis_metrics_to_json(const control::AxisMetrics& axis) {
  Json j = Json::object();
  j["final_error_m"] = number_or_null(axis.final_error_m);
  j["overshoot_pct"] = number_or_null(axis.overshoot_pct);
  j["rise_time_s"] = number_or_null(axis.rise_time_s);
  j["settling_time_s"] = number_or_null(axis.settling_time_s);
  j["rmse_m"] = number_or_null(axis.rmse_m);
  j["iae_m_s"] = number_or_null(axis.iae_m_s);
  return j;
}

Json tracking_to_json(const control::TrackingMetrics& tracking) {
  Json j = Json::object();
  for (std::size_t i = 0; i < 3; ++i) {
    const control::TrackingAxis& a = tracking.axis[i];
    j[kAxisNames[i]] = Json{
        {"rms_m", number_or_null(a.rms_m)}, {"max_m", number_or_null(a.max_m)}, {"lag_s", number_or_null(a.lag_s)}};
  }
  j["start_s"] = tracking.start_s;
  j["max_lag_s"] = tracking.max_lag_s;
  j["samples"] = tracking.samples;
  return j;
}

Json metrics_to_json(const control::RunMetrics& metrics, std::int64_t dropped_samples, double sim_time_s,
                     double wall_time_s) {
  Json j = Json::object();
  for (std::size_t i = 0; i < 3; ++i) j[kAxisNames[i]] = axis_metrics_to_json(metrics.axis[i]);
  j["samples"] = metrics.samples;
  j["dropped_samples"] = dropped_samples;
  j["sim_time_s"] = number_or_null(sim_time_s);
  j["wall_time_s"] = number_or_null(wall_time_s);
  j["realtime_factor"] = wall_time_s > 0.0 ? number_or_null(sim_time_s / wall_time_s) : Json(nullptr);
  j["effort_u2_s"] = number_or_null(metrics.effort_u2_s);
  if (metrics.tracking.active) j["tracking"] = tracking_to_json(metrics.tracking);
  return j;
}

std::string metrics_json(const control::RunMetrics& metrics, std::int64_t dropped_samples, double sim_time_s,
                         double wall_time_s) {
  return metrics_to_json(metrics, dropped_samples, sim_time_s, wall_time_s).dump();
}

}  // namespace softarm::server
