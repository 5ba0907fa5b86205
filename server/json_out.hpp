// JSON of what softarm reports: the stability report (check-gains, /api/stability) and the
// metrics line of a run (SPEC §6: `softarm simulate`, a trial's metrics). Keys keep the order
// they are written in (ordered_json), and every NaN or infinity becomes null: JSON has neither,
// and null is how SPEC §6 says "does not apply".
#pragma once

#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>

#include "control/metrics.hpp"
#include "control/params.hpp"
#include "control/stability.hpp"

namespace softarm::server {

using Json = nlohmann::ordered_json;

// v if finite, else null.
Json number_or_null(double v);

// ["kp","km","kv","alpha","ki"]: control::kGainFields' names, in their order (GET /api/config).
Json gain_names_json();
// {"kp":..,"km":..,"kv":..,"alpha":..,"ki":..}
Json gains_to_json(const control::Gains& gains);

// {"ok":..,"alpha_interval_exists":..,"alpha_min":..,"alpha_max":..,"inequalities":[{"id",
// "expression","lhs","rhs","margin","holds","gating","note"}, ...]}
Json stability_report_to_json(const control::StabilityReport& report);
std::string stability_report_json(const control::StabilityReport& report);
// What `softarm check-gains` prints: {"preset","gains","model":{"n","k","r","mass_kg"},"sigma_min",
// "sigma_dot_max"} followed by the report's fields (stability_report_to_json).
Json check_gains_to_json(const control::Preset& preset, const control::Gains& gains,
                         const control::StabilityReport& report);
// The same report as an aligned text table for people (check-gains prints it on stderr).
std::string stability_report_table(const control::StabilityReport& report);

// {"final_error_m","overshoot_pct","rise_time_s","settling_time_s","rmse_m","iae_m_s"}
Json axis_metrics_to_json(const control::AxisMetrics& axis);
// {"x":{"rms_m","max_m","lag_s"},"y":..,"z":..,"start_s","max_lag_s","samples"}
Json tracking_to_json(const control::TrackingMetrics& tracking);
// SPEC §6: {"x":{..},"y":{..},"z":{..},"samples":N,"dropped_samples":N,"sim_time_s":..,
// "wall_time_s":..,"realtime_factor":..}, then our extra "effort_u2_s" (SPEC §4's control
// effort) and, when a path ran, "tracking" (tracking_to_json). realtime_factor = sim / wall, null when wall_time_s is
// not positive.
Json metrics_to_json(const control::RunMetrics& metrics, std::int64_t dropped_samples, double sim_time_s,
                     double wall_time_s);
// The same on one line, without a trailing newline.
std::string metrics_json(const control::RunMetrics& metrics, std::int64_t dropped_samples, double sim_time_s,
                         double wall_time_s);

}  // namespace softarm::server
