// Trial figures as PNG (SPEC §5 GET /api/trials/{id}/plot.png, `softarm simulate --plot`): the tip
// coordinates against their targets and the control input over time, in stacked panels sharing
// the time axis, as the paper's Fig. 3-5; drawn off-screen with OpenCV.
//
// A trial streams through a PlotAccumulator one sample at a time (from the control loop's sample
// stream or a DB cursor), so it is never held in memory. The time range is given up front (the
// trial's first and last sample times, or its start and duration): that is what a DB row or a
// simulation knows before the first sample, and it keeps a single pass. Per signal and time bin
// the accumulator keeps min, max, first and last (M4 decimation): O(bins) memory whatever the
// sample count, and what is drawn is what a full-resolution plot would show at that width
// (a one-sample spike stays a vertical line, noise stays a band).
#pragma once

#include <array>
#include <cstdint>
#include <fstream>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "control/params.hpp"
#include "control/types.hpp"

namespace softarm::server {

struct SimulateOptions;

inline constexpr int kMinPlotSize_px = 320;
inline constexpr int kMaxPlotSize_px = 4000;
inline constexpr int kDefaultPlotWidth_px = 1200;
inline constexpr int kDefaultPlotHeight_px = 800;
inline constexpr int kMaxComparedTrials = 6;

// Signal groups, the names of the route's ?signals= (comma-separated). Each group is one panel,
// except tip: one panel per plotted tip coordinate (measured tip, target, and the simulated
// plant's true tip where it differs from the measured one).
enum class PlotSignal : std::uint8_t {
  kTip,       // "tip": tip_{x,y,z}_m vs target_{x,y,z}_m, m or mm
  kU,         // "u": control input u per FMA (model units, kPa for FMA presets)
  kPressure,  // "pressure": commanded chamber pressures p{j}{k}_kpa
  kTheta,     // "theta": theta{j}_rad and theta_hat{j}_rad
  kDelta,     // "delta": disturbance estimate delta_hat{j} (model units)
};

inline constexpr std::array<PlotSignal, 5> kAllPlotSignals{PlotSignal::kTip, PlotSignal::kU, PlotSignal::kPressure,
                                                           PlotSignal::kTheta, PlotSignal::kDelta};

const char* to_string(PlotSignal signal) noexcept;
// "tip,u" -> {kTip, kU}: panels in the order given, repeats ignored. Throws std::invalid_argument
// for an empty list or an unknown name (the message names it and lists the valid ones).
std::vector<PlotSignal> parse_plot_signals(std::string_view text);

struct PlotOptions {
  int width_px = kDefaultPlotWidth_px;                                   // kMinPlotSize_px .. kMaxPlotSize_px
  int height_px = kDefaultPlotHeight_px;                                 // kMinPlotSize_px .. kMaxPlotSize_px
  std::vector<PlotSignal> signals = {PlotSignal::kTip, PlotSignal::kU};  // top to bottom
};

// Throws std::invalid_argument naming the bad option (size out of range, no signals).
void validate(const PlotOptions& options);

// A vertical marker across every panel, e.g. a disturbance switching on.
struct PlotEvent {
  double t_s = 0.0;
  std::string label;
};

// What a figure says about a trial besides its samples.
struct FigureInfo {
  std::string name;                            // the title; in a comparison, the trial's name in every legend entry
  std::string preset;                          // shown in the title unless empty
  std::string estimator;                       // e.g. "integral", "rbfnn (default)"; shown in the title unless empty
  std::array<bool, 3> axes{true, true, true};  // tip coordinates with a panel: the regulated ones
  std::string u_unit = "kPa";                  // unit of u and delta_hat (SPEC §2: model units)
  std::vector<PlotEvent> events;
};

// The per-FMA signals a PlotAccumulator keeps.
enum class FmaSignal : std::uint8_t { kU, kPressure1, kPressure2, kPressure3, kTheta, kThetaHat, kDeltaHat };
inline constexpr int kFmaSignals = 7;

// Decimates a trial into time bins. Not thread-safe; add() is O(1), noexcept and allocates
// nothing, so it may run on the thread that produces the samples.
class PlotAccumulator {
 public:
  // One decimated time bin of one signal, in the signal's SI unit (or kPa / model units).
  struct Bin {
    float min = 1.0f;
    float max = 0.0f;  // min > max: no sample yet
    float first = 0.0f;
    float last = 0.0f;
    bool max_after_min = false;  // the maximum came after the minimum (drawing order)
    bool empty() const noexcept { return min > max; }
  };

  // Signal indices for bin(): tip, target and true tip per coordinate, then kFmaSignals per FMA.
  static constexpr int kSignals = 9 + kFmaSignals * control::kMaxFmas;
  static constexpr int tip_signal(int axis) noexcept { return axis; }
  static constexpr int target_signal(int axis) noexcept { return 3 + axis; }
  static constexpr int true_tip_signal(int axis) noexcept { return 6 + axis; }
  static constexpr int fma_signal(int fma, FmaSignal s) noexcept { return 9 + kFmaSignals * fma + static_cast<int>(s); }

  // Bins `columns` equal slices of [t0_s, t1_s] (t1_s == t0_s: one instant, every sample in bin
  // 0). Pass the figure's width or more: render merges bins into pixel columns exactly, fewer
  // bins than pixels only coarsen the time resolution. A sample outside the range counts in the
  // first or last bin; one with a non-finite t_s is ignored. Only the signal groups in `signals`
  // are kept (each costs time per sample); a figure can show only those. Throws
  // std::invalid_argument unless t0_s, t1_s are finite with t1_s >= t0_s and
  // 1 <= columns <= kMaxPlotSize_px.
  PlotAccumulator(double t0_s, double t1_s, int columns = kDefaultPlotWidth_px,
                  std::span<const PlotSignal> signals = kAllPlotSignals);

  // NaN values (a missing true tip) are skipped per signal. p{j}{k} are the commanded pressures
  // (Sample::command), as in the CSV.
  void add(const control::Sample& sample) noexcept;

  std::int64_t samples() const noexcept { return samples_; }
  int fmas() const noexcept { return fmas_; }  // the largest Sample::fmas seen (1 before any)
  bool has_true_tip() const noexcept { return has_true_tip_; }
  bool keeps(PlotSignal signal) const noexcept { return keeps_[static_cast<std::size_t>(signal)]; }
  double t0_s() const noexcept { return t0_s_; }
  double t1_s() const noexcept { return t1_s_; }
  int columns() const noexcept { return columns_; }
  // Time at the centre of bin `column`.
  double bin_time_s(int column) const noexcept;
  const Bin& bin(int signal, int column) const noexcept {
    return bins_[static_cast<std::size_t>(column) * kSignals + static_cast<std::size_t>(signal)];
  }

  // The accumulator as bytes, e.g. stored with a finished trial so that its figure needs no pass
  // over the samples; from_bytes() gives it back, or nullopt for anything to_bytes() of this
  // version did not write (another layout, truncated, inconsistent).
  std::vector<std::uint8_t> to_bytes() const;
  static std::optional<PlotAccumulator> from_bytes(std::span<const std::uint8_t> bytes);

  // For a run whose length is not known in advance (a trial while it is logged): it starts as
  // [t0_s, t0_s + span_s] in `columns` bins (even, >= 2) and, when a sample lands past its end,
  // merges neighbouring bins in pairs, doubling the span, as often as that takes (in place, no
  // allocation). Every signal is kept. Throws as the constructor, and for odd columns or a span
  // that is not > 0.
  static PlotAccumulator growing(double t0_s, double span_s, int columns);
  // The bins up to the last one with a sample (at least one), as an accumulator of a fixed range;
  // for a growing one that has doubled, between columns / 2 and columns of them.
  PlotAccumulator trimmed() const;

 private:
  void double_span() noexcept;

  double t0_s_;
  double t1_s_;
  int columns_;
  double bins_per_s_;
  std::int64_t samples_ = 0;
  int fmas_ = 1;
  bool has_true_tip_ = false;
  bool grows_ = false;
  std::array<bool, kAllPlotSignals.size()> keeps_{};
  std::vector<Bin> bins_;  // [column][signal]: one sample touches one contiguous row
};

// One trial of a comparison figure.
struct PlotTrial {
  const PlotAccumulator* data = nullptr;
  FigureInfo info;
};

// An entry of a panel's legend; the colour is exactly the line's (before anti-aliasing).
struct PlotLegendEntry {
  std::string label;  // e.g. "x tip", "u1 integral"
  std::array<std::uint8_t, 3> rgb{};
  bool dashed = false;
};

// Where one panel landed in the image and what its axes span, so a caller (a test, an image
// map on the dashboard) can turn pixels into values. Coordinates are pixel centres.
struct PlotPanel {
  std::string title;  // y axis title with unit, e.g. "x (mm)", "u (kPa)"
  int left_px = 0;    // the plot area (inside the frame)
  int top_px = 0;
  int width_px = 0;
  int height_px = 0;
  double t0_s = 0.0;        // time at the left edge of the plot area
  double t1_s = 1.0;        // ... and at the right edge
  double y_min = 0.0;       // axis value at the bottom edge, in the axis unit
  double y_max = 1.0;       // ... and at the top edge
  double unit_scale = 1.0;  // axis unit per unit of the signal (1000 for a tip panel in mm)
  std::vector<PlotLegendEntry> legend;

  // Image column of time t_s and image row of a signal value (in the signal's unit, e.g. metres).
  double column_of(double t_s) const noexcept { return left_px + (t_s - t0_s) / (t1_s - t0_s) * width_px - 0.5; }
  double row_of(double value) const noexcept {
    return top_px + (y_max - value * unit_scale) / (y_max - y_min) * height_px - 0.5;
  }
};

struct PlotFigure {
  std::vector<std::uint8_t> png;  // the encoded image
  std::vector<PlotPanel> panels;  // top to bottom
};

// One trial. Throws std::invalid_argument for bad options (validate), a trial without samples or
// without a signal asked for (PlotAccumulator::keeps), or a height too small for the panels.
PlotFigure render_plot(const PlotAccumulator& trial, const FigureInfo& info, const PlotOptions& options = {});

// 2 .. kMaxComparedTrials trials on the same axes (time axis: the union of their ranges), one
// colour per trial, every legend entry naming its trial (FigureInfo::name). Targets equal in every
// trial are drawn once. Tip panels: the union of the trials' axes; u_unit and events from the
// first trial. Throws std::invalid_argument as render_plot, and for a trial count out of range.
PlotFigure render_comparison(std::span<const PlotTrial> trials, const std::string& title,
                             const PlotOptions& options = {});

// The figure of `softarm simulate --plot FILE`, streamed: the file is opened (and truncated) up
// front so that a bad path fails before the run, not after it.
class PlotFile {
 public:
  PlotFile(const std::string& path, FigureInfo info, double t0_s, double t1_s, PlotOptions options = {});
  bool is_open() const noexcept;
  void add(const control::Sample& sample) noexcept { data_.add(sample); }
  // Renders and writes the PNG; throws std::runtime_error if writing fails, std::invalid_argument
  // as render_plot.
  void finish();

 private:
  std::string path_;
  FigureInfo info_;
  PlotOptions options_;
  PlotAccumulator data_;
  std::ofstream file_;
};

// A heatmap of one value over a table of cells (`softarm sweep --plot`: settle time over a grid
// of targets), with a colour bar; misses are crossed out, empty cells (no run) left white.
struct HeatmapCell {
  enum class Kind : std::uint8_t { kEmpty, kValue, kMiss };
  Kind kind = Kind::kEmpty;
  double value = 0.0;  // kValue
};

struct Heatmap {
  std::string title;
  std::string value_title;                 // the colour bar's, with unit
  std::string row_title;                   // the vertical axis's, with unit
  std::string column_title;                // the horizontal axis's
  std::vector<std::string> row_labels;     // top to bottom
  std::vector<std::string> column_labels;  // left to right
  std::vector<HeatmapCell> cells;          // [row][column]
};

inline constexpr int kDefaultHeatmapWidth_px = 1000;
inline constexpr int kDefaultHeatmapHeight_px = 700;

// The PNG. Colours: viridis from the smallest to the largest value (0 at the bottom when all
// values are >= 0). Throws std::invalid_argument for a table whose cells do not match its labels
// or a size outside kMinPlotSize_px .. kMaxPlotSize_px.
std::vector<std::uint8_t> render_heatmap(const Heatmap& map, int width_px = kDefaultHeatmapWidth_px,
                                         int height_px = kDefaultHeatmapHeight_px);

// The part of a figure's FigureInfo that every figure of a run shares (simulate, stored trials,
// tune): its name, the preset, the estimator ("rbfnn (default)" when an RBFNN estimator's set is
// known), the preset's regulated coordinates as panels and the unit of u (SPEC §2: kPa for the
// FMA presets, model units for paper-sim, whose u is an ideal moment).
FigureInfo run_trial_info(std::string name, const control::Preset& preset, control::EstimatorKind estimator,
                          std::string_view rbfnn_set = {});
// The force's on/off markers, as every figure draws them: "force on (|F| N)" at t0_s and
// "force off" after duration_s, if it ends.
void add_force_events(FigureInfo& info, double t0_s, double force_n, std::optional<double> duration_s);

// Title, legend and panels for a `softarm simulate` run: named after the plot file's stem
// ("paper-fig3.png" -> "paper-fig3"), the preset's regulated coordinates, the estimator with its
// RBFNN parameter set, force on/off markers.
FigureInfo simulate_trial_info(const SimulateOptions& options, const control::Preset& preset);

}  // namespace softarm::server
