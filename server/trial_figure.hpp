// Figures of trials stored in the database: one trial, or several overlaid on the same axes.
// GET /api/trials/{id}/plot.png (with ?compare=) and `softarm figure` both draw through here, so
// a figure in docs/ is exactly what the dashboard shows for the same trials.
#pragma once

#include <cstdint>
#include <span>
#include <stdexcept>
#include <string>

#include "control/params.hpp"
#include "db/database.hpp"
#include "server/plot.hpp"

namespace softarm::server {

// A finished trial's decimated copy (the "plot_summary" blob, App) has at least this many bins:
// figures up to this width are drawn from it, with no pass over the samples.
inline constexpr int kPlotSummaryColumns = 2000;

// A trial that cannot be drawn: kNotFound (no such id) or kNoSamples (nothing logged yet).
class StoredTrialError : public std::runtime_error {
 public:
  enum class Kind { kNotFound, kNoSamples };
  StoredTrialError(Kind kind, const std::string& what) : std::runtime_error(what), kind_(kind) {}
  Kind kind() const noexcept { return kind_; }

 private:
  Kind kind_;
};

// Title, legend name and panels of a stored trial: its name ("trial N" when it has none), preset
// and estimator; the panels of its own preset's regulated coordinates (`softarm simulate --db`
// may have stored a preset other than the server's), `fallback` for a preset name unknown here.
FigureInfo stored_trial_info(const db::TrialRecord& trial, const control::Preset& fallback);

// The figure of the trial ids[0] alone, or of all of them overlaid (render_comparison: one
// colour per trial, every legend entry naming its trial). `title`: the figure's title (empty: the
// trial's name, or "trials A, B and C"). A finished trial with a decimated copy is drawn from it
// when the figure is at most kPlotSummaryColumns wide. Throws StoredTrialError, and
// std::invalid_argument as render_plot / render_comparison (bad options, too many trials).
PlotFigure render_stored_trials(db::Database& reader, std::span<const std::int64_t> ids, const std::string& title,
                                const PlotOptions& options, const control::Preset& fallback);

// info with the trial's plan steps added as markers "step i" at their times (its plan_step
// events): what every stored figure of a plan's trial shows, plot.png and `softarm figure`.
FigureInfo with_plan_steps(db::Database& reader, std::int64_t trial_id, FigureInfo info);

struct FigureOptions;

// `softarm figure`: draws the trials into options.out. Throws CliError (exit 2) for a missing or
// unreadable database, an unknown trial or one without samples; std::runtime_error if the PNG
// cannot be written. Returns the exit code.
int run_figure(const FigureOptions& options);

// The --db of figure and export: an existing file (never created: a typo must not pass for "no
// trial"), opened without crash recovery (a server may be logging into it). CliError otherwise.
db::Database open_stored_database(const std::string& path);

}  // namespace softarm::server
