#include "server/trial_figure.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <optional>
#include <vector>

#include "control/metrics.hpp"
#include "control/presets.hpp"
#include "server/cli.hpp"
#include "server/json_out.hpp"

namespace softarm::server {

FigureInfo stored_trial_info(const db::TrialRecord& trial, const control::Preset& fallback) {
  // What the config recorded (`softarm simulate --db`): the RBFNN set, the force's markers as
  // `simulate --plot` draws them. A config without them (or not an object) just has none.
  const Json config = Json::parse(trial.config_json, nullptr, false);
  const Json set = config.is_object() ? config.value("rbfnn", Json()) : Json();
  FigureInfo info = run_trial_info(trial.name.empty() ? "trial " + std::to_string(trial.id) : trial.name,
                                   control::find_preset(trial.preset).value_or(fallback), trial.estimator,
                                   set.is_string() ? set.get<std::string>() : std::string());
  info.preset = trial.preset;  // as stored, also when this build does not know it
  const Json force = config.is_object() ? config.value("force", Json()) : Json();
  if (force.is_object() && force.value("t0_s", Json()).is_number() && force.value("force_n", Json()).is_array()) {
    double norm2 = 0.0;
    for (const Json& f : force["force_n"])
      if (f.is_number()) norm2 += f.get<double>() * f.get<double>();
    const Json duration = force.value("duration_s", Json());
    add_force_events(info, force["t0_s"].get<double>(), std::sqrt(norm2),
                     duration.is_number() ? std::optional<double>(duration.get<double>()) : std::nullopt);
  }
  return info;
}

// A plan's steps, as the trial's plan_step events logged them: vertical lines "step i".
FigureInfo with_plan_steps(db::Database& reader, std::int64_t trial_id, FigureInfo info) {
  for (const db::EventRecord& e : reader.list_events(trial_id)) {
    if (e.kind != "plan_step" || !e.t_s) continue;
    const Json payload = Json::parse(e.payload_json, nullptr, false);
    const std::string index = payload.is_object() && payload.contains("index") ? payload["index"].dump() : "?";
    info.events.push_back({*e.t_s, "step " + index});
  }
  return info;
}

PlotFigure render_stored_trials(db::Database& reader, std::span<const std::int64_t> ids, const std::string& title,
                                const PlotOptions& options, const control::Preset& fallback) {
  if (ids.empty()) throw std::invalid_argument("plot: no trial to draw");
  if (ids.size() > static_cast<std::size_t>(kMaxComparedTrials)) {
    throw std::invalid_argument("plot: a comparison takes 2.." + std::to_string(kMaxComparedTrials) + " trials, got " +
                                std::to_string(ids.size()));
  }
  validate(options);
  std::vector<std::unique_ptr<PlotAccumulator>> data;
  std::vector<PlotTrial> trials;
  for (const std::int64_t trial_id : ids) {
    const std::optional<db::TrialRecord> trial = reader.get_trial(trial_id);
    if (!trial) throw StoredTrialError(StoredTrialError::Kind::kNotFound, "no trial " + std::to_string(trial_id));
    // A finished long trial has its decimated copy: no pass over the samples.
    if (trial->status != db::TrialStatus::kRunning && options.width_px <= kPlotSummaryColumns) {
      if (const auto bytes = reader.trial_blob(trial_id, "plot_summary")) {
        if (std::optional<PlotAccumulator> summary = PlotAccumulator::from_bytes(*bytes)) {
          data.push_back(std::make_unique<PlotAccumulator>(std::move(*summary)));
          trials.push_back(
              PlotTrial{data.back().get(), with_plan_steps(reader, trial_id, stored_trial_info(*trial, fallback))});
          continue;
        }
      }
    }
    // The time range first (from the two ends of the trial), so the accumulator keeps O(width)
    // per signal in the one pass over the samples.
    const std::optional<std::pair<double, double>> range = reader.time_range(trial_id);
    if (!range) {
      throw StoredTrialError(StoredTrialError::Kind::kNoSamples,
                             "trial " + std::to_string(trial_id) + " has no samples yet");
    }
    const auto [t0, t1] = *range;
    data.push_back(std::make_unique<PlotAccumulator>(t0, std::max(t1, t0 + 1e-3), options.width_px,
                                                     std::span<const PlotSignal>(options.signals)));
    PlotAccumulator& acc = *data.back();
    reader.for_each_sample(trial_id, [&](const control::Sample& s) { acc.add(s); });
    trials.push_back(PlotTrial{&acc, with_plan_steps(reader, trial_id, stored_trial_info(*trial, fallback))});
  }
  if (trials.size() == 1) {
    if (!title.empty()) trials[0].info.name = title;
    return render_plot(*trials[0].data, trials[0].info, options);
  }
  std::string heading = title;
  if (heading.empty()) {
    heading = "trials";
    for (std::size_t i = 0; i < ids.size(); ++i) {
      heading += i == 0 ? " " : (i + 1 == ids.size() ? " and " : ", ");
      heading += std::to_string(ids[i]);
    }
  }
  return render_comparison(trials, heading, options);
}

db::Database open_stored_database(const std::string& path) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) throw CliError("--db: no database file '" + path + "'");
  try {
    return db::Database(path, db::DatabaseOptions::second_connection());
  } catch (const db::DbError& e) {
    throw CliError("--db: cannot read '" + path + "' as a softarm database: " + e.what());
  }
}

int run_figure(const FigureOptions& options) {
  db::Database reader = open_stored_database(options.db);
  PlotOptions plot;
  if (options.width_px) plot.width_px = *options.width_px;
  if (options.height_px) plot.height_px = *options.height_px;
  if (!options.signals.empty()) plot.signals = parse_plot_signals(options.signals);
  PlotFigure figure;
  try {
    figure = render_stored_trials(reader, options.trials, options.title, plot, *control::find_preset("paper-sim"));
  } catch (const StoredTrialError& e) {
    throw CliError(std::string(e.what()) + " in '" + options.db + "'");
  } catch (const std::invalid_argument& e) {
    throw CliError(e.what());  // e.g. a height too small for the panels asked for
  }
  std::ofstream file(options.out, std::ios::binary | std::ios::trunc);
  if (!file) throw CliError("cannot write '" + options.out + "'");
  file.write(reinterpret_cast<const char*>(figure.png.data()), static_cast<std::streamsize>(figure.png.size()));
  file.flush();
  if (!file) throw std::runtime_error("error writing '" + options.out + "'");
  std::cerr << "figure: " << options.trials.size() << (options.trials.size() == 1 ? " trial" : " trials") << " -> "
            << options.out << " (" << plot.width_px << "x" << plot.height_px << ")\n";
  return 0;
}

}  // namespace softarm::server
