#include "server/plot.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "control/metrics.hpp"
#include "server/cli.hpp"
#include "server/png.hpp"

namespace softarm::server {
namespace {

using Rgb = std::array<std::uint8_t, 3>;
using Bin = PlotAccumulator::Bin;

// The bytes of a whole 8-bit, 3-channel image (rows `step` apart) for encode_png.
std::span<const std::uint8_t> mat_bytes(const cv::Mat& img) {
  return {img.data, img.step * static_cast<std::size_t>(img.rows)};
}

// Tableau 10, the palette most plotting libraries default to.
constexpr Rgb kBlue{31, 119, 180};
constexpr Rgb kOrange{255, 127, 14};
constexpr Rgb kGreen{44, 160, 44};
constexpr Rgb kRed{214, 39, 40};
constexpr Rgb kPurple{148, 103, 189};
constexpr Rgb kBrown{140, 86, 75};
constexpr Rgb kDarkGray{70, 70, 70};
constexpr Rgb kCyan{23, 190, 207};
constexpr std::array<Rgb, kMaxComparedTrials> kTrialColours{kBlue, kRed, kGreen, kPurple, kBrown, kCyan};
constexpr std::array<Rgb, control::kMaxFmas> kFmaColours{kBlue, kRed};
constexpr std::array<std::array<Rgb, control::kChambers>, control::kMaxFmas> kChamberColours{
    {{kBlue, kOrange, kGreen}, {kRed, kPurple, kBrown}}};

constexpr int kFont = cv::FONT_HERSHEY_SIMPLEX;
constexpr int kShift = 4;  // fixed-point bits of the drawing coordinates (1/16 px)
constexpr double kOne = 1 << kShift;
constexpr const char* kAxisNames[3] = {"x", "y", "z"};
// A tip span above this is drawn in metres, else in millimetres.
constexpr double kMetreSpan_m = 0.1;
// The true tip gets its own line only where it differs from the measured tip by more than this.
constexpr double kTrueTipTolerance_m = 1e-6;

cv::Scalar bgr(const Rgb& c) { return cv::Scalar(c[2], c[1], c[0]); }

// c mixed with white: 0 = c, 1 = white.
Rgb tint(const Rgb& c, double white) {
  Rgb out{};
  for (int i = 0; i < 3; ++i) out[i] = static_cast<std::uint8_t>(std::lround(c[i] + (255 - c[i]) * white));
  return out;
}

// --- decimated data --------------------------------------------------------------------------

// a then b in time.
Bin merge(const Bin& a, const Bin& b) {
  Bin m;
  m.first = a.first;
  m.last = b.last;
  const bool min_in_b = b.min < a.min;
  const bool max_in_b = b.max > a.max;
  m.min = min_in_b ? b.min : a.min;
  m.max = max_in_b ? b.max : a.max;
  if (min_in_b == max_in_b)
    m.max_after_min = min_in_b ? b.max_after_min : a.max_after_min;
  else
    m.max_after_min = max_in_b;
  return m;
}

struct Extent {
  double lo = std::numeric_limits<double>::infinity();
  double hi = -std::numeric_limits<double>::infinity();
  bool empty() const { return lo > hi; }
  void add(double v) {
    lo = std::min(lo, v);
    hi = std::max(hi, v);
  }
  void add(const Extent& e) {
    lo = std::min(lo, e.lo);
    hi = std::max(hi, e.hi);
  }
};

Extent extent(const PlotAccumulator& data, int signal) {
  Extent e;
  for (int c = 0; c < data.columns(); ++c) {
    const Bin& b = data.bin(signal, c);
    if (b.empty()) continue;
    e.add(b.min);
    e.add(b.max);
  }
  return e;
}

bool differs(const PlotAccumulator& data, int a, int b, double tolerance) {
  for (int c = 0; c < data.columns(); ++c) {
    const Bin& x = data.bin(a, c);
    const Bin& y = data.bin(b, c);
    if (x.empty() || y.empty()) continue;
    if (std::abs(x.min - y.min) > tolerance || std::abs(x.max - y.max) > tolerance) return true;
  }
  return false;
}

// --- what goes where -------------------------------------------------------------------------

struct Trace {
  const PlotAccumulator* data = nullptr;
  int signal = 0;
  PlotLegendEntry style;
  bool thin = false;
};

struct PanelSpec {
  std::string title;
  double unit_scale = 1.0;
  std::vector<Trace> traces;
};

std::string with_name(const std::string& label, const FigureInfo& info, bool comparison) {
  return comparison && !info.name.empty() ? label + " " + info.name : label;
}

void add_trace(PanelSpec& panel, const PlotAccumulator& data, int signal, std::string label, Rgb colour, bool dashed,
               bool thin = false) {
  if (extent(data, signal).empty()) return;  // e.g. a second FMA the trial does not have
  panel.traces.push_back(Trace{&data, signal, PlotLegendEntry{std::move(label), colour, dashed}, thin});
}

int max_fmas(std::span<const PlotTrial> trials) {
  int fmas = 1;
  for (const PlotTrial& t : trials) fmas = std::max(fmas, t.data->fmas());
  return fmas;
}

void tip_panels(std::span<const PlotTrial> trials, bool comparison, std::vector<PanelSpec>& panels) {
  std::array<bool, 3> axes{};
  for (const PlotTrial& t : trials)
    for (int a = 0; a < 3; ++a) axes[a] = axes[a] || t.info.axes[a];
  double span_m = 0.0;
  for (int a = 0; a < 3; ++a) {
    if (!axes[a]) continue;
    for (const PlotTrial& t : trials) {
      Extent e = extent(*t.data, PlotAccumulator::tip_signal(a));
      e.add(extent(*t.data, PlotAccumulator::target_signal(a)));
      if (t.data->has_true_tip()) e.add(extent(*t.data, PlotAccumulator::true_tip_signal(a)));
      if (!e.empty()) span_m = std::max(span_m, e.hi - e.lo);
    }
  }
  const bool metres = span_m > kMetreSpan_m;
  for (int a = 0; a < 3; ++a) {
    if (!axes[a]) continue;
    PanelSpec panel;
    const std::string axis = kAxisNames[a];
    panel.title = axis + (metres ? " (m)" : " (mm)");
    panel.unit_scale = metres ? 1.0 : 1000.0;
    for (std::size_t i = 0; i < trials.size(); ++i) {
      const Rgb colour = comparison ? kTrialColours[i] : kBlue;
      add_trace(panel, *trials[i].data, PlotAccumulator::tip_signal(a),
                with_name(axis + " tip", trials[i].info, comparison), colour, false);
    }
    for (std::size_t i = 0; i < trials.size(); ++i) {
      const PlotAccumulator& d = *trials[i].data;
      if (!d.has_true_tip() ||
          !differs(d, PlotAccumulator::tip_signal(a), PlotAccumulator::true_tip_signal(a), kTrueTipTolerance_m))
        continue;
      const Rgb colour = comparison ? tint(kTrialColours[i], 0.45) : kGreen;
      add_trace(panel, d, PlotAccumulator::true_tip_signal(a), with_name(axis + " true", trials[i].info, comparison),
                colour, false, true);
    }
    // One target line when every trial holds the same constant target (the usual comparison).
    bool shared = comparison;
    const Extent first = extent(*trials[0].data, PlotAccumulator::target_signal(a));
    for (const PlotTrial& t : trials) {
      const Extent e = extent(*t.data, PlotAccumulator::target_signal(a));
      shared = shared && !e.empty() && !first.empty() && e.hi - e.lo < 1e-9 && std::abs(e.lo - first.lo) < 1e-9;
    }
    if (shared) {
      add_trace(panel, *trials[0].data, PlotAccumulator::target_signal(a), axis + " target", kDarkGray, true);
    } else {
      for (std::size_t i = 0; i < trials.size(); ++i) {
        const Rgb colour = comparison ? tint(kTrialColours[i], 0.3) : kOrange;
        add_trace(panel, *trials[i].data, PlotAccumulator::target_signal(a),
                  with_name(axis + " target", trials[i].info, comparison), colour, true);
      }
    }
    panels.push_back(std::move(panel));
  }
}

void fma_panel(std::span<const PlotTrial> trials, bool comparison, PlotSignal signal, std::vector<PanelSpec>& panels) {
  PanelSpec panel;
  const std::string& u_unit = trials[0].info.u_unit;
  switch (signal) {
    case PlotSignal::kU: panel.title = "u (" + u_unit + ")"; break;
    case PlotSignal::kPressure: panel.title = "pressure (kPa)"; break;
    case PlotSignal::kTheta: panel.title = "theta (rad)"; break;
    case PlotSignal::kDelta: panel.title = "delta_hat (" + u_unit + ")"; break;
    case PlotSignal::kTip: return;
  }
  const int fmas = max_fmas(trials);
  for (std::size_t i = 0; i < trials.size(); ++i) {
    const PlotAccumulator& d = *trials[i].data;
    const FigureInfo& info = trials[i].info;
    const Rgb trial_colour = kTrialColours[i];
    for (int j = 0; j < fmas; ++j) {
      const std::string n = std::to_string(j + 1);
      const Rgb colour = comparison ? trial_colour : kFmaColours[j];
      const bool second = j > 0;
      switch (signal) {
        case PlotSignal::kU:
          add_trace(panel, d, PlotAccumulator::fma_signal(j, FmaSignal::kU), with_name("u" + n, info, comparison),
                    colour, comparison && second);
          break;
        case PlotSignal::kPressure:
          for (int k = 0; k < control::kChambers; ++k) {
            const FmaSignal s = static_cast<FmaSignal>(static_cast<int>(FmaSignal::kPressure1) + k);
            const Rgb c = comparison ? tint(trial_colour, 0.35 * k) : kChamberColours[j][k];
            add_trace(panel, d, PlotAccumulator::fma_signal(j, s),
                      with_name("p" + n + std::to_string(k + 1), info, comparison), c, comparison && second);
          }
          break;
        case PlotSignal::kTheta: {
          const Rgb c = comparison && second ? tint(trial_colour, 0.45) : colour;
          add_trace(panel, d, PlotAccumulator::fma_signal(j, FmaSignal::kTheta),
                    with_name("theta" + n, info, comparison), c, false);
          add_trace(panel, d, PlotAccumulator::fma_signal(j, FmaSignal::kThetaHat),
                    with_name("theta_hat" + n, info, comparison), c, true);
          break;
        }
        case PlotSignal::kDelta:
          add_trace(panel, d, PlotAccumulator::fma_signal(j, FmaSignal::kDeltaHat),
                    with_name("delta_hat" + n, info, comparison), colour, comparison && second);
          break;
        case PlotSignal::kTip: break;
      }
    }
  }
  panels.push_back(std::move(panel));
}

// --- axes ------------------------------------------------------------------------------------

struct Ticks {
  std::vector<double> values;
  int decimals = 0;
  bool scientific = false;
};

// Steps of 1, 2 or 5 times a power of ten, about `target` of them over [lo, hi] (at most
// target + 2).
Ticks nice_ticks(double lo, double hi, int target) {
  Ticks t;
  target = std::max(target, 1);
  const double raw = (hi - lo) / target;
  double magnitude = std::pow(10.0, std::floor(std::log10(raw)));
  const double norm = raw / magnitude;
  int mult = norm < 1.5 ? 1 : norm < 3.5 ? 2 : norm < 7.5 ? 5 : 10;
  if ((hi - lo) / (mult * magnitude) > target + 2) mult = mult == 1 ? 2 : mult == 2 ? 5 : 10;
  const double step = mult * magnitude;
  const int power = static_cast<int>(std::floor(std::log10(step) + 1e-9));
  t.decimals = std::max(0, -power);
  t.scientific = power < -4 || std::max(std::abs(lo), std::abs(hi)) >= 1e6;
  for (double k = std::ceil(lo / step - 1e-9); k * step <= hi + 1e-9 * step; k += 1.0) {
    const double v = k * step;
    t.values.push_back(std::abs(v) < step * 1e-6 ? 0.0 : v);
  }
  return t;
}

std::string tick_label(double v, const Ticks& t) {
  char buffer[40];
  if (t.scientific)
    std::snprintf(buffer, sizeof buffer, "%.3g", v);
  else
    std::snprintf(buffer, sizeof buffer, "%.*f", t.decimals, v);
  return buffer;
}

// [lo, hi] with a margin, never empty.
Extent padded(Extent e) {
  if (e.empty()) return Extent{0.0, 1.0};
  const double span = e.hi - e.lo;
  if (span <= 1e-12 * std::max(1.0, std::abs(e.lo))) {
    const double half = e.lo == 0.0 ? 1.0 : std::abs(e.lo) * 0.05;
    return Extent{e.lo - half, e.hi + half};
  }
  return Extent{e.lo - 0.06 * span, e.hi + 0.06 * span};
}

// --- layout ----------------------------------------------------------------------------------

struct Style {
  double font = 0.5;  // tick labels, legend, axis titles
  double title_font = 0.65;
  int text_thickness = 1;
  int line = 2;  // data lines
  int thin = 1;
  int pad = 8;
  int tick = 5;
  int text_h = 10;  // cap height of `font`
  int legend_line_h = 18;
  int sample_len = 28;  // legend line sample
  int dash = 10;
  int gap = 6;
  int min_plot_h = 30;

  explicit Style(const PlotOptions& o) {
    const double s = std::clamp(std::min(o.width_px / 1200.0, o.height_px / 800.0), 0.7, 3.0);
    font = 0.5 * s;
    title_font = 0.62 * s;
    text_thickness = s >= 1.8 ? 2 : 1;
    line = std::max(1, static_cast<int>(std::lround(2.0 * s)));
    thin = std::max(1, static_cast<int>(std::lround(1.0 * s)));
    pad = static_cast<int>(std::lround(8 * s));
    tick = static_cast<int>(std::lround(5 * s));
    int baseline = 0;
    text_h = cv::getTextSize("0Ay", kFont, font, text_thickness, &baseline).height;
    legend_line_h = static_cast<int>(std::lround(text_h * 1.9));
    sample_len = static_cast<int>(std::lround(28 * s));
    dash = static_cast<int>(std::lround(9 * s));
    gap = static_cast<int>(std::lround(6 * s));
    min_plot_h = 3 * text_h;
  }
  int text_width(const std::string& text, double scale = 0.0) const {
    int baseline = 0;
    return cv::getTextSize(text, kFont, scale > 0.0 ? scale : font, text_thickness, &baseline).width;
  }
};

struct LegendItem {
  int row = 0;
  int x = 0;  // relative to the plot area's left edge
};

struct PanelLayout {
  PlotPanel panel;
  Ticks y_ticks;
  std::vector<LegendItem> legend;
  int header_h = 0;
};

struct Layout {
  int title_h = 0;
  int left = 0;
  int right = 0;
  int bottom_h = 0;
  Ticks t_ticks;
  std::vector<PanelLayout> panels;
};

int legend_entry_width(const Style& st, const PlotLegendEntry& e) {
  return st.sample_len + st.gap + st.text_width(e.label);
}

// Flows the legend entries into rows of at most `width`; returns the rows used.
int flow_legend(const Style& st, const std::vector<Trace>& traces, int width, std::vector<LegendItem>& items) {
  items.clear();
  int row = 0;
  int x = 0;
  const int spacing = 3 * st.gap;
  for (const Trace& t : traces) {
    const int w = legend_entry_width(st, t.style);
    if (x > 0 && x + w > width) {
      ++row;
      x = 0;
    }
    items.push_back(LegendItem{row, x});
    x += w + spacing;
  }
  return traces.empty() ? 0 : row + 1;
}

Layout make_layout(const PlotOptions& o, const Style& st, const std::vector<PanelSpec>& specs, double t0_s,
                   double t1_s) {
  Layout layout;
  const int n = static_cast<int>(specs.size());
  layout.title_h = 2 * st.pad + cv::getTextSize("Ag", kFont, st.title_font, st.text_thickness, nullptr).height;
  layout.bottom_h = st.tick + st.pad + 2 * st.text_h + st.pad + st.pad;
  std::vector<Extent> ranges;
  for (const PanelSpec& spec : specs) {
    Extent e;
    for (const Trace& t : spec.traces) {
      const Extent x = extent(*t.data, t.signal);
      if (!x.empty()) e.add(Extent{x.lo * spec.unit_scale, x.hi * spec.unit_scale});
    }
    ranges.push_back(padded(e));
  }
  // The left margin depends on the tick labels, which depend on the panel height, which depends
  // on the legend rows, which depend on the width the margin leaves: iterate until the margin
  // holds the labels (two passes as a rule; a narrower result is kept as is).
  layout.left = st.pad * 3 + st.text_h + st.text_width("-0.000");
  for (int pass = 0; pass < 4; ++pass) {
    const int time_label_w = st.text_width(tick_label(t1_s, nice_ticks(t0_s, t1_s, 8)));
    layout.right = std::max(2 * st.pad, time_label_w / 2 + st.pad);
    const int plot_w = o.width_px - layout.left - layout.right;
    if (plot_w < 4 * st.sample_len)
      throw std::invalid_argument("width " + std::to_string(o.width_px) + " px is too small");
    layout.panels.assign(static_cast<std::size_t>(n), PanelLayout{});
    int headers = 0;
    for (int i = 0; i < n; ++i) {
      PanelLayout& p = layout.panels[i];
      const int rows = flow_legend(st, specs[i].traces, plot_w, p.legend);
      p.header_h = std::max(rows, 1) * st.legend_line_h + st.pad / 2;
      headers += p.header_h;
    }
    const int available = o.height_px - layout.title_h - layout.bottom_h - headers - (n - 1) * st.pad;
    const int plot_h = available / std::max(n, 1);
    if (plot_h < st.min_plot_h) {
      throw std::invalid_argument("height " + std::to_string(o.height_px) + " px is too small for " +
                                  std::to_string(n) + " panels; ask for fewer signals or a taller figure");
    }
    int y = layout.title_h;
    int label_w = 0;
    for (int i = 0; i < n; ++i) {
      PanelLayout& p = layout.panels[i];
      PlotPanel& panel = p.panel;
      panel.title = specs[i].title;
      panel.unit_scale = specs[i].unit_scale;
      panel.left_px = layout.left;
      panel.width_px = plot_w;
      panel.top_px = y + p.header_h;
      panel.height_px = plot_h;
      panel.t0_s = t0_s;
      panel.t1_s = t1_s;
      panel.y_min = ranges[i].lo;
      panel.y_max = ranges[i].hi;
      for (const Trace& t : specs[i].traces) panel.legend.push_back(t.style);
      const int target = std::clamp(plot_h * 2 / (5 * st.text_h), 3, 8);
      p.y_ticks = nice_ticks(panel.y_min, panel.y_max, target);
      for (double v : p.y_ticks.values) label_w = std::max(label_w, st.text_width(tick_label(v, p.y_ticks)));
      y = panel.top_px + plot_h + st.pad;
    }
    const int needed = st.pad + st.text_h + 2 * st.pad + label_w + st.tick;
    if (pass > 0 && needed <= layout.left) break;
    layout.left = needed;
  }
  const PlotPanel& last = layout.panels.back().panel;
  const int label_w = st.text_width(tick_label(t1_s, nice_ticks(t0_s, t1_s, 8))) + 6 * st.pad;
  layout.t_ticks = nice_ticks(t0_s, t1_s, std::clamp(last.width_px / label_w, 2, 16));
  return layout;
}

// --- drawing ---------------------------------------------------------------------------------

void put_text(cv::Mat& img, const std::string& text, cv::Point baseline_left, double scale, const Rgb& colour,
              int thickness) {
  cv::putText(img, text, baseline_left, kFont, scale, bgr(colour), thickness, cv::LINE_AA);
}

// Text turned 90 degrees anticlockwise, centred on `centre`.
void put_vertical_text(cv::Mat& img, const std::string& text, cv::Point centre, double scale, int thickness) {
  int baseline = 0;
  const cv::Size size = cv::getTextSize(text, kFont, scale, thickness, &baseline);
  const int margin = 2;
  cv::Mat tile(size.height + baseline + 2 * margin, size.width + 2 * margin, CV_8UC3, cv::Scalar::all(255));
  cv::putText(tile, text, cv::Point(margin, margin + size.height), kFont, scale, bgr(kDarkGray), thickness,
              cv::LINE_AA);
  cv::Mat turned;
  cv::rotate(tile, turned, cv::ROTATE_90_COUNTERCLOCKWISE);
  const cv::Rect want(centre.x - turned.cols / 2, centre.y - turned.rows / 2, turned.cols, turned.rows);
  const cv::Rect rect = want & cv::Rect(0, 0, img.cols, img.rows);
  if (rect.empty()) return;
  cv::Mat dst = img(rect);
  cv::min(dst, turned(cv::Rect(rect.x - want.x, rect.y - want.y, rect.width, rect.height)), dst);
}

// A dashed polyline in fixed-point coordinates; the dash pattern runs on along the whole line.
void dashed_polyline(cv::Mat& img, const std::vector<cv::Point>& pts, const cv::Scalar& colour, int thickness,
                     double dash, double gap) {
  const double period = dash + gap;
  double phase = 0.0;  // position within the pattern, px
  for (std::size_t i = 1; i < pts.size(); ++i) {
    const cv::Point2d a(pts[i - 1].x / kOne, pts[i - 1].y / kOne);
    const cv::Point2d b(pts[i].x / kOne, pts[i].y / kOne);
    const double length = std::hypot(b.x - a.x, b.y - a.y);
    double s = 0.0;
    while (s < length) {
      const bool on = phase < dash;
      const double run = std::min(length - s, on ? dash - phase : period - phase);
      if (on) {
        const cv::Point2d p = a + (b - a) * (s / length);
        const cv::Point2d q = a + (b - a) * ((s + run) / length);
        cv::line(img, cv::Point(static_cast<int>(std::lround(p.x * kOne)), static_cast<int>(std::lround(p.y * kOne))),
                 cv::Point(static_cast<int>(std::lround(q.x * kOne)), static_cast<int>(std::lround(q.y * kOne))),
                 colour, thickness, cv::LINE_AA, kShift);
      }
      s += run;
      phase = std::fmod(phase + run, period);
    }
  }
}

void draw_line(cv::Mat& img, const std::vector<cv::Point>& pts, const Rgb& colour, int thickness, bool dashed,
               const Style& st) {
  if (pts.empty()) return;
  if (pts.size() == 1) {
    cv::circle(img, pts[0], thickness * static_cast<int>(kOne), bgr(colour), cv::FILLED, cv::LINE_AA, kShift);
    return;
  }
  if (dashed)
    dashed_polyline(img, pts, bgr(colour), thickness, st.dash, st.gap);
  else
    cv::polylines(img, pts, false, bgr(colour), thickness, cv::LINE_AA, kShift);
}

// The trace as M4 points per pixel column (first, min/max in time order, last): the lines between
// them are what drawing every sample at this width would colour.
std::vector<cv::Point> trace_points(const Trace& trace, const PlotPanel& panel) {
  const PlotAccumulator& d = *trace.data;
  std::vector<cv::Point> pts;
  pts.reserve(static_cast<std::size_t>(std::min(d.columns(), panel.width_px)) * 4);
  const double rows_per_unit = panel.height_px / (panel.y_max - panel.y_min);
  auto y_fixed = [&](float v) {
    const double y = (panel.y_max - v * panel.unit_scale) * rows_per_unit - 0.5;
    return static_cast<int>(std::lround(std::clamp(y, -1e5, 1e5) * kOne));
  };
  auto push = [&](int x, float v) {
    const cv::Point p(x, y_fixed(v));
    if (pts.empty() || pts.back() != p) pts.push_back(p);
  };
  auto flush = [&](int column, const Bin& b) {
    const int x = column * static_cast<int>(kOne);
    push(x, b.first);
    push(x, b.max_after_min ? b.min : b.max);
    push(x, b.max_after_min ? b.max : b.min);
    push(x, b.last);
  };
  int column = -1;
  Bin acc;
  const double px_per_s = panel.width_px / (panel.t1_s - panel.t0_s);
  for (int c = 0; c < d.columns(); ++c) {
    const Bin& b = d.bin(trace.signal, c);
    if (b.empty()) continue;
    const int px =
        std::clamp(static_cast<int>(std::floor((d.bin_time_s(c) - panel.t0_s) * px_per_s)), 0, panel.width_px - 1);
    if (px != column) {
      if (column >= 0) flush(column, acc);
      column = px;
      acc = b;
    } else {
      acc = merge(acc, b);
    }
  }
  if (column >= 0) flush(column, acc);
  return pts;
}

void draw_panel(cv::Mat& img, const PanelLayout& p, const PanelSpec& spec, const Layout& layout, const Style& st,
                const std::vector<PlotEvent>& events, bool first, bool last) {
  const PlotPanel& panel = p.panel;
  const cv::Rect area(panel.left_px, panel.top_px, panel.width_px, panel.height_px);
  const cv::Scalar grid(232, 232, 232);
  const Rgb axis_colour{60, 60, 60};
  cv::Mat roi = img(area);

  // Grid.
  std::vector<int> y_rows;
  for (double v : p.y_ticks.values) {
    const int row = static_cast<int>(std::lround(panel.row_of(v / panel.unit_scale)));
    y_rows.push_back(row);
    if (row >= area.y && row < area.y + area.height)
      cv::line(img, {area.x, row}, {area.x + area.width - 1, row}, grid, 1);
  }
  std::vector<int> t_cols;
  for (double t : layout.t_ticks.values) {
    const int col = static_cast<int>(std::lround(panel.column_of(t)));
    t_cols.push_back(col);
    if (col >= area.x && col < area.x + area.width)
      cv::line(img, {col, area.y}, {col, area.y + area.height - 1}, grid, 1);
  }

  // Events under the data.
  for (const PlotEvent& e : events) {
    if (!(e.t_s >= panel.t0_s && e.t_s <= panel.t1_s)) continue;
    const int x = static_cast<int>(std::lround(panel.column_of(e.t_s))) - area.x;
    const std::vector<cv::Point> line{{x * static_cast<int>(kOne), 0},
                                      {x * static_cast<int>(kOne), (area.height - 1) * static_cast<int>(kOne)}};
    draw_line(roi, line, Rgb{150, 150, 150}, 1, true, st);
  }

  for (const Trace& t : spec.traces) {
    draw_line(roi, trace_points(t, panel), t.style.rgb, t.thin ? st.thin : st.line, t.style.dashed, st);
  }

  // Event labels over the data, on a white box.
  if (first) {
    for (const PlotEvent& e : events) {
      if (e.label.empty() || !(e.t_s >= panel.t0_s && e.t_s <= panel.t1_s)) continue;
      const int x = static_cast<int>(std::lround(panel.column_of(e.t_s)));
      const int w = st.text_width(e.label);
      const int tx = x + st.gap + w < area.x + area.width ? x + st.gap : x - st.gap - w;
      const int ty = area.y + st.pad + st.text_h;
      cv::rectangle(img, cv::Rect(tx - 2, ty - st.text_h - 3, w + 4, st.text_h + 6), cv::Scalar::all(255), cv::FILLED);
      put_text(img, e.label, {tx, ty}, st.font, Rgb{110, 110, 110}, st.text_thickness);
    }
  }

  // Frame, ticks, tick labels.
  cv::rectangle(img, cv::Rect(area.x - 1, area.y - 1, area.width + 2, area.height + 2), bgr(axis_colour), 1);
  for (std::size_t i = 0; i < y_rows.size(); ++i) {
    const int row = y_rows[i];
    if (row < area.y - 1 || row > area.y + area.height) continue;
    cv::line(img, {area.x - 1 - st.tick, row}, {area.x - 1, row}, bgr(axis_colour), 1);
    const std::string label = tick_label(p.y_ticks.values[i], p.y_ticks);
    const int w = st.text_width(label);
    put_text(img, label, {area.x - 1 - st.tick - st.pad / 2 - w, row + st.text_h / 2}, st.font, axis_colour,
             st.text_thickness);
  }
  for (std::size_t i = 0; i < t_cols.size(); ++i) {
    const int col = t_cols[i];
    if (col < area.x - 1 || col > area.x + area.width) continue;
    const int y0 = area.y + area.height;
    cv::line(img, {col, y0}, {col, y0 + st.tick}, bgr(axis_colour), 1);
    if (!last) continue;
    const std::string label = tick_label(layout.t_ticks.values[i], layout.t_ticks);
    const int w = st.text_width(label);
    put_text(img, label, {col - w / 2, y0 + st.tick + st.pad / 2 + st.text_h}, st.font, axis_colour, st.text_thickness);
  }
  if (last) {
    const std::string title = "time (s)";
    const int w = st.text_width(title);
    put_text(img, title,
             {area.x + area.width / 2 - w / 2, area.y + area.height + st.tick + st.pad + 2 * st.text_h + st.pad},
             st.font, kDarkGray, st.text_thickness);
  }

  // y axis title: turned, left of the tick labels; shrunk if the panel is shorter than the text.
  double scale = st.font;
  while (st.text_width(panel.title, scale) > area.height && scale > 0.3) scale *= 0.9;
  put_vertical_text(img, panel.title, {st.pad + st.text_h / 2 + 2, area.y + area.height / 2}, scale, st.text_thickness);

  // Legend in the header strip above the plot area.
  const int header_top = area.y - 1 - p.header_h;
  for (std::size_t i = 0; i < p.legend.size(); ++i) {
    const Trace& t = spec.traces[i];
    const int x = area.x + p.legend[i].x;
    const int yc = header_top + p.legend[i].row * st.legend_line_h + st.legend_line_h / 2 + st.pad / 4;
    const std::vector<cv::Point> sample{{x * static_cast<int>(kOne), yc * static_cast<int>(kOne)},
                                        {(x + st.sample_len) * static_cast<int>(kOne), yc * static_cast<int>(kOne)}};
    draw_line(img, sample, t.style.rgb, t.thin ? st.thin : st.line, t.style.dashed, st);
    put_text(img, t.style.label, {x + st.sample_len + st.gap, yc + st.text_h / 2}, st.font, kDarkGray,
             st.text_thickness);
  }
}

void draw_title(cv::Mat& img, const Style& st, const Layout& layout, const std::string& title,
                const std::string& note) {
  const int available = img.cols - 2 * st.pad;
  const int note_w = note.empty() ? 0 : st.text_width(note);
  double scale = st.title_font;
  std::string text = title;
  while (st.text_width(text, scale) > available && scale > 0.35) scale *= 0.92;
  while (text.size() > 4 && st.text_width(text, scale) > available) text = text.substr(0, text.size() - 4) + "...";
  const int baseline = layout.title_h - st.pad - 2;
  const int x = layout.left;
  const int w = st.text_width(text, scale);
  put_text(img, text, {std::max(st.pad, std::min(x, img.cols - st.pad - w)), baseline}, scale, Rgb{20, 20, 20},
           st.text_thickness);
  if (note_w > 0 && std::max(x, st.pad) + w + 3 * st.pad + note_w < img.cols - layout.right) {
    put_text(img, note, {img.cols - layout.right - note_w, baseline}, st.font, Rgb{120, 120, 120}, st.text_thickness);
  }
}

// "paper-fig3: preset paper-sim, estimator integral"
std::string trial_title(const FigureInfo& info) {
  std::string details = info.preset.empty() ? "" : "preset " + info.preset;
  if (!info.estimator.empty()) details += (details.empty() ? "" : ", ") + ("estimator " + info.estimator);
  std::string title = info.name.empty() ? "trial" : info.name;
  return details.empty() ? title : title + ": " + details;
}

PlotFigure render(std::span<const PlotTrial> trials, const std::string& title, const std::string& note,
                  const PlotOptions& options, bool comparison) {
  validate(options);
  for (const PlotTrial& t : trials) {
    if (t.data == nullptr) throw std::invalid_argument("plot: a trial without data");
    const std::string trial = "plot: trial" + (t.info.name.empty() ? std::string() : " '" + t.info.name + "'");
    if (t.data->samples() == 0) throw std::invalid_argument(trial + " has no samples");
    for (PlotSignal signal : options.signals) {
      if (!t.data->keeps(signal))
        throw std::invalid_argument(trial + " was accumulated without signal '" + std::string(to_string(signal)) + "'");
    }
  }
  std::vector<PanelSpec> specs;
  for (PlotSignal s : options.signals) {
    if (s == PlotSignal::kTip)
      tip_panels(trials, comparison, specs);
    else
      fma_panel(trials, comparison, s, specs);
  }
  if (specs.empty()) throw std::invalid_argument("plot: nothing to draw (no tip coordinate selected)");

  double t0_s = trials[0].data->t0_s();
  double t1_s = trials[0].data->t1_s();
  for (const PlotTrial& t : trials) {
    t0_s = std::min(t0_s, t.data->t0_s());
    t1_s = std::max(t1_s, t.data->t1_s());
  }
  if (t1_s <= t0_s) {
    t0_s -= 0.5;
    t1_s += 0.5;
  }

  const Style st(options);
  const Layout layout = make_layout(options, st, specs, t0_s, t1_s);
  cv::Mat img(options.height_px, options.width_px, CV_8UC3, cv::Scalar::all(255));
  draw_title(img, st, layout, title, note);
  const std::vector<PlotEvent>& events = trials[0].info.events;
  for (std::size_t i = 0; i < specs.size(); ++i) {
    draw_panel(img, layout.panels[i], specs[i], layout, st, events, i == 0, i + 1 == specs.size());
  }

  PlotFigure figure;
  // The encoder's defaults are what OpenCV's imencode did here (Sub filter, zlib level 1, RLE):
  // 2-3x faster than level 6, for files ~30 % larger.
  figure.png = encode_png(mat_bytes(img), img.cols, img.rows, img.step, PixelOrder::kBgr);
  for (const PanelLayout& p : layout.panels) figure.panels.push_back(p.panel);
  return figure;
}

}  // namespace

const char* to_string(PlotSignal signal) noexcept {
  switch (signal) {
    case PlotSignal::kTip: return "tip";
    case PlotSignal::kU: return "u";
    case PlotSignal::kPressure: return "pressure";
    case PlotSignal::kTheta: return "theta";
    case PlotSignal::kDelta: return "delta";
  }
  return "tip";
}

std::vector<PlotSignal> parse_plot_signals(std::string_view text) {
  const std::string valid = "tip, u, pressure, theta, delta";
  std::vector<PlotSignal> signals;
  std::string_view rest = text;
  while (true) {
    const std::size_t comma = rest.find(',');
    std::string_view item = rest.substr(0, comma);
    while (!item.empty() && item.front() == ' ') item.remove_prefix(1);
    while (!item.empty() && item.back() == ' ') item.remove_suffix(1);
    if (item.empty())
      throw std::invalid_argument("signals: empty entry in '" + std::string(text) + "'; signals: " + valid);
    const auto found = std::find_if(kAllPlotSignals.begin(), kAllPlotSignals.end(),
                                    [&](PlotSignal s) { return item == to_string(s); });
    if (found == kAllPlotSignals.end()) {
      throw std::invalid_argument("signals: unknown signal '" + std::string(item) + "'; signals: " + valid);
    }
    if (std::find(signals.begin(), signals.end(), *found) == signals.end()) signals.push_back(*found);
    if (comma == std::string_view::npos) break;
    rest.remove_prefix(comma + 1);
  }
  return signals;
}

void validate(const PlotOptions& options) {
  auto check = [](int v, const char* what) {
    if (v < kMinPlotSize_px || v > kMaxPlotSize_px) {
      throw std::invalid_argument(std::string(what) + " must be " + std::to_string(kMinPlotSize_px) + ".." +
                                  std::to_string(kMaxPlotSize_px) + " px, got " + std::to_string(v));
    }
  };
  check(options.width_px, "width");
  check(options.height_px, "height");
  if (options.signals.empty())
    throw std::invalid_argument("signals: none given; signals: tip, u, pressure, theta, delta");
}

PlotAccumulator::PlotAccumulator(double t0_s, double t1_s, int columns, std::span<const PlotSignal> signals)
    : t0_s_(t0_s), t1_s_(t1_s), columns_(columns) {
  for (PlotSignal signal : signals) keeps_[static_cast<std::size_t>(signal)] = true;
  if (!std::isfinite(t0_s) || !std::isfinite(t1_s) || t1_s < t0_s) {
    throw std::invalid_argument("plot: time range must be finite with t1 >= t0");
  }
  if (columns < 1 || columns > kMaxPlotSize_px) {
    throw std::invalid_argument("plot: columns must be 1.." + std::to_string(kMaxPlotSize_px) + ", got " +
                                std::to_string(columns));
  }
  bins_per_s_ = t1_s > t0_s ? columns / (t1_s - t0_s) : 0.0;
  bins_.resize(static_cast<std::size_t>(columns) * kSignals);
}

namespace {

// to_bytes() layout, native byte order (the file stays on the machine that wrote it).
struct PlotBytesHeader {
  std::uint32_t magic = 0x31504153;  // "SAP1"; a new layout is a new magic
  std::uint32_t bin_size = sizeof(PlotAccumulator::Bin);
  double t0_s = 0.0;
  double t1_s = 0.0;
  std::int64_t samples = 0;
  std::int32_t columns = 0;
  std::int32_t fmas = 1;
  std::uint8_t has_true_tip = 0;
  std::array<std::uint8_t, kAllPlotSignals.size()> keeps{};
};

}  // namespace

std::vector<std::uint8_t> PlotAccumulator::to_bytes() const {
  PlotBytesHeader h;
  h.t0_s = t0_s_;
  h.t1_s = t1_s_;
  h.samples = samples_;
  h.columns = columns_;
  h.fmas = fmas_;
  h.has_true_tip = has_true_tip_ ? 1 : 0;
  for (std::size_t i = 0; i < keeps_.size(); ++i) h.keeps[i] = keeps_[i] ? 1 : 0;
  std::vector<std::uint8_t> out(sizeof h + bins_.size() * sizeof(Bin));
  std::memcpy(out.data(), &h, sizeof h);
  std::memcpy(out.data() + sizeof h, bins_.data(), bins_.size() * sizeof(Bin));
  return out;
}

std::optional<PlotAccumulator> PlotAccumulator::from_bytes(std::span<const std::uint8_t> bytes) {
  PlotBytesHeader h;
  if (bytes.size() < sizeof h) return std::nullopt;
  std::memcpy(&h, bytes.data(), sizeof h);
  const PlotBytesHeader expected;
  if (h.magic != expected.magic || h.bin_size != sizeof(Bin) || h.columns < 1 || h.columns > kMaxPlotSize_px ||
      h.fmas < 1 || h.fmas > control::kMaxFmas || !std::isfinite(h.t0_s) || !std::isfinite(h.t1_s) || h.t1_s < h.t0_s)
    return std::nullopt;
  const std::size_t bins = static_cast<std::size_t>(h.columns) * kSignals;
  if (bytes.size() != sizeof h + bins * sizeof(Bin)) return std::nullopt;
  std::vector<PlotSignal> signals;
  for (std::size_t i = 0; i < kAllPlotSignals.size(); ++i)
    if (h.keeps[i] != 0) signals.push_back(static_cast<PlotSignal>(i));  // keeps_ is indexed by the enum
  PlotAccumulator acc(h.t0_s, h.t1_s, h.columns, signals);
  acc.samples_ = h.samples;
  acc.fmas_ = h.fmas;
  acc.has_true_tip_ = h.has_true_tip != 0;
  std::memcpy(acc.bins_.data(), bytes.data() + sizeof h, bins * sizeof(Bin));
  return acc;
}

PlotAccumulator PlotAccumulator::growing(double t0_s, double span_s, int columns) {
  if (!(span_s > 0.0) || !std::isfinite(span_s)) throw std::invalid_argument("plot: a growing range needs a span > 0");
  if (columns < 2 || columns % 2 != 0)
    throw std::invalid_argument("plot: a growing range needs an even number of columns");
  PlotAccumulator acc(t0_s, t0_s + span_s, columns);
  acc.grows_ = true;
  return acc;
}

namespace {

// The bin of two neighbouring ones, `a` the earlier.
Bin merged(const Bin& a, const Bin& b) noexcept {
  if (b.empty()) return a;
  if (a.empty()) return b;
  Bin out;
  out.min = std::min(a.min, b.min);
  out.max = std::max(a.max, b.max);
  out.first = a.first;
  out.last = b.last;
  // The earlier bin holds an extreme it shares with the later one (put() keeps the first).
  const bool min_in_a = a.min <= b.min;
  const bool max_in_a = a.max >= b.max;
  if (min_in_a == max_in_a) {
    out.max_after_min = min_in_a ? a.max_after_min : b.max_after_min;
  } else {
    out.max_after_min = min_in_a;  // min in a, max in b: the maximum came later
  }
  return out;
}

}  // namespace

void PlotAccumulator::double_span() noexcept {
  const int half = columns_ / 2;
  for (int c = 0; c < half; ++c) {
    Bin* to = &bins_[static_cast<std::size_t>(c) * kSignals];
    const Bin* a = &bins_[static_cast<std::size_t>(2 * c) * kSignals];
    const Bin* b = a + kSignals;
    for (int k = 0; k < kSignals; ++k) to[k] = merged(a[k], b[k]);
  }
  std::fill(bins_.begin() + static_cast<std::ptrdiff_t>(half) * kSignals, bins_.end(), Bin{});
  t1_s_ = t0_s_ + 2.0 * (t1_s_ - t0_s_);
  bins_per_s_ = columns_ / (t1_s_ - t0_s_);
}

PlotAccumulator PlotAccumulator::trimmed() const {
  int used = 1;
  for (int c = columns_ - 1; c > 0; --c) {
    const Bin* row = &bins_[static_cast<std::size_t>(c) * kSignals];
    if (std::any_of(row, row + kSignals, [](const Bin& b) { return !b.empty(); })) {
      used = c + 1;
      break;
    }
  }
  std::vector<PlotSignal> signals;
  for (std::size_t i = 0; i < kAllPlotSignals.size(); ++i)
    if (keeps_[i]) signals.push_back(static_cast<PlotSignal>(i));
  const double t1 = bins_per_s_ > 0.0 ? t0_s_ + used / bins_per_s_ : t0_s_;
  PlotAccumulator out(t0_s_, t1, used, signals);
  out.samples_ = samples_;
  out.fmas_ = fmas_;
  out.has_true_tip_ = has_true_tip_;
  std::copy(bins_.begin(), bins_.begin() + static_cast<std::ptrdiff_t>(used) * kSignals, out.bins_.begin());
  return out;
}

double PlotAccumulator::bin_time_s(int column) const noexcept {
  return bins_per_s_ > 0.0 ? t0_s_ + (column + 0.5) / bins_per_s_ : t0_s_;
}

namespace {

inline void put(Bin& b, double value) noexcept {
  const float v = static_cast<float>(value);
  if (!std::isfinite(v)) return;
  if (b.empty()) {
    b.min = b.max = b.first = b.last = v;
    return;
  }
  b.last = v;
  if (v < b.min) {
    b.min = v;
    b.max_after_min = false;
  } else if (v > b.max) {
    b.max = v;
    b.max_after_min = true;
  }
}

}  // namespace

void PlotAccumulator::add(const control::Sample& s) noexcept {
  if (!std::isfinite(s.t_s)) return;
  if (grows_) {
    // Past the end (the last bin is [t1 - 1/bins_per_s, t1)): double until it fits.
    while (s.t_s >= t1_s_ && s.t_s - t0_s_ < 1e12) double_span();
  }
  const double position = (s.t_s - t0_s_) * bins_per_s_;
  const int column = position <= 0.0 ? 0 : position >= columns_ - 1 ? columns_ - 1 : static_cast<int>(position);
  Bin* row = &bins_[static_cast<std::size_t>(column) * kSignals];
  if (keeps(PlotSignal::kTip)) {
    for (int a = 0; a < 3; ++a) {
      put(row[tip_signal(a)], s.tip_m[a]);
      put(row[target_signal(a)], s.target_m[a]);
    }
    if (s.has_true_tip) {
      has_true_tip_ = true;
      for (int a = 0; a < 3; ++a) put(row[true_tip_signal(a)], s.true_tip_m[a]);
    }
  }
  const int fmas = std::clamp(s.fmas, 1, control::kMaxFmas);
  fmas_ = std::max(fmas_, fmas);
  for (int j = 0; j < fmas; ++j) {
    Bin* f = row + fma_signal(j, FmaSignal::kU);
    if (keeps(PlotSignal::kU)) put(f[0], s.command[j].u);
    if (keeps(PlotSignal::kPressure)) {
      put(f[1], s.command[j].pressure_kpa[0]);
      put(f[2], s.command[j].pressure_kpa[1]);
      put(f[3], s.command[j].pressure_kpa[2]);
    }
    if (keeps(PlotSignal::kTheta)) {
      put(f[4], s.fma[j].theta_rad);
      put(f[5], s.fma[j].theta_hat_rad);
    }
    if (keeps(PlotSignal::kDelta)) put(f[6], s.fma[j].delta_hat);
  }
  ++samples_;
}

PlotFigure render_plot(const PlotAccumulator& trial, const FigureInfo& info, const PlotOptions& options) {
  const PlotTrial one{&trial, info};
  // Thousands separated; appended, not inserted (GCC 12 -O3 warns falsely on insert, -Wrestrict).
  const std::string digits = std::to_string(trial.samples());
  std::string count;
  for (std::size_t i = 0; i < digits.size(); ++i) {
    if (i > 0 && (digits.size() - i) % 3 == 0 && digits[i - 1] != '-') count += ',';
    count += digits[i];
  }
  const std::string note = count + (trial.samples() == 1 ? " sample" : " samples");
  return render(std::span<const PlotTrial>(&one, 1), trial_title(info), note, options, false);
}

PlotFigure render_comparison(std::span<const PlotTrial> trials, const std::string& title, const PlotOptions& options) {
  if (trials.size() < 2 || trials.size() > static_cast<std::size_t>(kMaxComparedTrials)) {
    throw std::invalid_argument("plot: a comparison takes 2.." + std::to_string(kMaxComparedTrials) + " trials, got " +
                                std::to_string(trials.size()));
  }
  return render(trials, title.empty() ? "comparison" : title, {}, options, true);
}

std::vector<std::uint8_t> render_heatmap(const Heatmap& map, int width_px, int height_px) {
  const std::size_t rows = map.row_labels.size();
  const std::size_t columns = map.column_labels.size();
  if (rows == 0 || columns == 0 || map.cells.size() != rows * columns)
    throw std::invalid_argument("heatmap: " + std::to_string(map.cells.size()) + " cells for " + std::to_string(rows) +
                                " rows and " + std::to_string(columns) + " columns");
  PlotOptions size;
  size.width_px = width_px;
  size.height_px = height_px;
  validate(size);
  const Style st(size);
  double lo = std::numeric_limits<double>::infinity();
  double hi = -lo;
  for (const HeatmapCell& c : map.cells)
    if (c.kind == HeatmapCell::Kind::kValue && std::isfinite(c.value)) {
      lo = std::min(lo, c.value);
      hi = std::max(hi, c.value);
    }
  if (!(lo <= hi)) lo = 0.0, hi = 1.0;
  if (lo >= 0.0) lo = 0.0;
  if (hi <= lo) hi = lo + 1.0;
  const Ticks bar_ticks = nice_ticks(lo, hi, 6);
  // A 256-entry viridis table: OpenCV's colour map applied to a ramp.
  cv::Mat ramp(1, 256, CV_8UC1);
  for (int i = 0; i < 256; ++i) ramp.at<std::uint8_t>(0, i) = static_cast<std::uint8_t>(i);
  cv::Mat lut;
  cv::applyColorMap(ramp, lut, cv::COLORMAP_VIRIDIS);
  const auto colour_of = [&](double v) {
    const int i = std::clamp(static_cast<int>(std::lround((v - lo) / (hi - lo) * 255.0)), 0, 255);
    const cv::Vec3b c = lut.at<cv::Vec3b>(0, i);
    return cv::Scalar(c[0], c[1], c[2]);
  };

  int row_label_w = 0;
  for (const std::string& l : map.row_labels) row_label_w = std::max(row_label_w, st.text_width(l));
  int bar_label_w = 0;
  for (double v : bar_ticks.values) bar_label_w = std::max(bar_label_w, st.text_width(tick_label(v, bar_ticks)));
  const int title_h = 2 * st.pad + cv::getTextSize("Ag", kFont, st.title_font, st.text_thickness, nullptr).height;
  const int left = st.pad * 3 + st.text_h + row_label_w + st.tick;
  const int bar_w = std::max(12, width_px / 50);
  const int right = st.pad * 4 + bar_w + st.tick + bar_label_w + st.text_h + st.pad;
  const int bottom = st.pad * 3 + 2 * st.text_h + st.tick;
  const int plot_w = width_px - left - right;
  const int plot_h = height_px - title_h - bottom;
  if (plot_w < static_cast<int>(columns) || plot_h < static_cast<int>(rows))
    throw std::invalid_argument("heatmap: " + std::to_string(width_px) + "x" + std::to_string(height_px) +
                                " px is too small for " + std::to_string(rows) + "x" + std::to_string(columns) +
                                " cells");
  cv::Mat img(height_px, width_px, CV_8UC3, cv::Scalar::all(255));
  // Title, shrunk to fit.
  double scale = st.title_font;
  while (st.text_width(map.title, scale) > width_px - 2 * st.pad && scale > 0.3) scale *= 0.92;
  put_text(img, map.title, {st.pad, title_h - st.pad - 2}, scale, Rgb{20, 20, 20}, st.text_thickness);

  const auto cell_x = [&](std::size_t c) { return left + static_cast<int>(plot_w * c / columns); };
  const auto cell_y = [&](std::size_t r) { return title_h + static_cast<int>(plot_h * r / rows); };
  const Rgb grey{200, 200, 200};
  for (std::size_t r = 0; r < rows; ++r) {
    for (std::size_t c = 0; c < columns; ++c) {
      const HeatmapCell& cell = map.cells[r * columns + c];
      const cv::Rect box(cell_x(c), cell_y(r), cell_x(c + 1) - cell_x(c), cell_y(r + 1) - cell_y(r));
      if (cell.kind == HeatmapCell::Kind::kValue) {
        cv::rectangle(img, box, colour_of(cell.value), cv::FILLED);
        // The value itself where it fits, dark on the bright end of the map, white on the dark.
        const std::string text = tick_label(cell.value, Ticks{{}, 2, false});
        if (st.text_width(text) + 4 < box.width && st.text_h * 2 < box.height) {
          const bool bright = (cell.value - lo) / (hi - lo) > 0.6;
          put_text(img, text, {box.x + (box.width - st.text_width(text)) / 2, box.y + (box.height + st.text_h) / 2},
                   st.font, bright ? Rgb{20, 20, 20} : Rgb{255, 255, 255}, st.text_thickness);
        }
      } else if (cell.kind == HeatmapCell::Kind::kMiss) {
        cv::rectangle(img, box, bgr(Rgb{235, 235, 235}), cv::FILLED);
        const int inset = std::max(2, std::min(box.width, box.height) / 6);
        const cv::Point a(box.x + inset, box.y + inset), b(box.x + box.width - inset, box.y + box.height - inset);
        cv::line(img, a, b, bgr(kRed), st.line + 1, cv::LINE_AA);
        cv::line(img, {a.x, b.y}, {b.x, a.y}, bgr(kRed), st.line + 1, cv::LINE_AA);
      }
      cv::rectangle(img, box, bgr(grey), st.thin);
    }
  }
  cv::rectangle(img, cv::Rect(left, title_h, plot_w, plot_h), bgr(kDarkGray), st.thin);
  // Row labels left of their rows, column labels under their columns (every k-th if crowded).
  for (std::size_t r = 0; r < rows; ++r) {
    const int y = (cell_y(r) + cell_y(r + 1) + st.text_h) / 2;
    put_text(img, map.row_labels[r], {left - st.tick - st.text_width(map.row_labels[r]), y}, st.font, kDarkGray,
             st.text_thickness);
  }
  int widest = 0;
  for (const std::string& l : map.column_labels) widest = std::max(widest, st.text_width(l));
  const std::size_t every = std::max<std::size_t>(
      1, static_cast<std::size_t>((widest + 2 * st.pad) * static_cast<int>(columns) / plot_w + 1));
  for (std::size_t c = 0; c < columns; c += every) {
    const int x = (cell_x(c) + cell_x(c + 1)) / 2;
    put_text(img, map.column_labels[c],
             {x - st.text_width(map.column_labels[c]) / 2, title_h + plot_h + st.tick + st.text_h + st.pad / 2},
             st.font, kDarkGray, st.text_thickness);
  }
  if (!map.column_title.empty())
    put_text(img, map.column_title, {left + (plot_w - st.text_width(map.column_title)) / 2, height_px - st.pad},
             st.font, kDarkGray, st.text_thickness);
  if (!map.row_title.empty())
    put_vertical_text(img, map.row_title, {st.pad + st.text_h / 2 + 1, title_h + plot_h / 2}, st.font,
                      st.text_thickness);
  // Colour bar with ticks and its title.
  const int bar_x = left + plot_w + 3 * st.pad;
  for (int y = 0; y < plot_h; ++y) {
    const double v = hi - (hi - lo) * (y + 0.5) / plot_h;
    cv::line(img, {bar_x, title_h + y}, {bar_x + bar_w - 1, title_h + y}, colour_of(v), 1);
  }
  cv::rectangle(img, cv::Rect(bar_x, title_h, bar_w, plot_h), bgr(kDarkGray), st.thin);
  for (double v : bar_ticks.values) {
    const int y = title_h + static_cast<int>(std::lround((hi - v) / (hi - lo) * plot_h));
    cv::line(img, {bar_x + bar_w, y}, {bar_x + bar_w + st.tick, y}, bgr(kDarkGray), st.thin);
    put_text(img, tick_label(v, bar_ticks), {bar_x + bar_w + st.tick + 2, y + st.text_h / 2}, st.font, kDarkGray,
             st.text_thickness);
  }
  put_vertical_text(img, map.value_title, {width_px - st.pad - st.text_h / 2 - 1, title_h + plot_h / 2}, st.font,
                    st.text_thickness);
  return encode_png(mat_bytes(img), img.cols, img.rows, img.step, PixelOrder::kBgr);
}

namespace {

int validated_width(const PlotOptions& options) {
  validate(options);
  return options.width_px;
}

}  // namespace

PlotFile::PlotFile(const std::string& path, FigureInfo info, double t0_s, double t1_s, PlotOptions options)
    : path_(path),
      info_(std::move(info)),
      options_(std::move(options)),
      data_(t0_s, t1_s, validated_width(options_), options_.signals),
      file_(path, std::ios::binary | std::ios::trunc) {}

bool PlotFile::is_open() const noexcept { return file_.is_open() && file_.good(); }

void PlotFile::finish() {
  const PlotFigure figure = render_plot(data_, info_, options_);
  file_.write(reinterpret_cast<const char*>(figure.png.data()), static_cast<std::streamsize>(figure.png.size()));
  file_.flush();
  if (!file_) throw std::runtime_error("error writing '" + path_ + "'");
}

FigureInfo run_trial_info(std::string name, const control::Preset& preset, control::EstimatorKind estimator,
                          std::string_view rbfnn_set) {
  FigureInfo info;
  info.name = std::move(name);
  info.preset = preset.name;
  info.estimator = control::to_string(estimator);
  if (control::is_rbfnn(estimator) && !rbfnn_set.empty()) info.estimator += " (" + std::string(rbfnn_set) + ")";
  info.axes = control::regulated_axes(preset);
  info.u_unit = preset.plant.regulator.enabled ? "kPa" : "model units";
  return info;
}

void add_force_events(FigureInfo& info, double t0_s, double force_n, std::optional<double> duration_s) {
  char label[64];
  std::snprintf(label, sizeof label, "force on (%g N)", force_n);
  info.events.push_back({t0_s, label});
  if (duration_s) info.events.push_back({t0_s + *duration_s, "force off"});
}

FigureInfo simulate_trial_info(const SimulateOptions& options, const control::Preset& preset) {
  std::string name = std::filesystem::path(options.plot).stem().string();
  FigureInfo info =
      run_trial_info(name.empty() ? "simulate" : std::move(name), preset, options.estimator, options.rbfnn);
  if (options.force)
    add_force_events(info, options.force->t0_s, options.force->force_n.norm(), options.force->duration_s);
  return info;
}

}  // namespace softarm::server
