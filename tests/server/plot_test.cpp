#include "server/plot.hpp"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <unistd.h>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <random>
#include <string>
#include <vector>

#include "control/presets.hpp"
#include "server/cli.hpp"
#include "server/simulation.hpp"

namespace softarm::server {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;
using Rgb = std::array<std::uint8_t, 3>;

constexpr double kDt_s = 1e-3;
constexpr double kStart_m = 0.1;
constexpr double kTarget_m = 0.5;
constexpr double kTau_s = 2.0;

// A first-order step response of x from kStart_m towards kTarget_m, u rising with it.
double step_x(double t_s, double tau_s = kTau_s) { return kTarget_m - (kTarget_m - kStart_m) * std::exp(-t_s / tau_s); }

control::Sample step_sample(std::int64_t seq, double tau_s = kTau_s) {
  control::Sample s;
  s.seq = seq;
  s.t_s = static_cast<double>(seq) * kDt_s;
  s.tip_m = control::Vec3(step_x(s.t_s, tau_s), 0.8, 0.0);
  s.target_m = control::Vec3(kTarget_m, 0.8, 0.0);
  s.fmas = 1;
  s.command[0].u = 2.0 * (1.0 - std::exp(-s.t_s / tau_s));
  s.fma[0].theta_rad = s.tip_m.x();
  return s;
}

PlotAccumulator step_trial(double duration_s, double tau_s = kTau_s, int columns = kDefaultPlotWidth_px) {
  const auto n = static_cast<std::int64_t>(std::llround(duration_s / kDt_s)) + 1;
  PlotAccumulator acc(0.0, static_cast<double>(n - 1) * kDt_s, columns);
  for (std::int64_t i = 0; i < n; ++i) acc.add(step_sample(i, tau_s));
  return acc;
}

FigureInfo x_only(const std::string& name) {
  FigureInfo info;
  info.name = name;
  info.preset = "paper-sim";
  info.estimator = "integral";
  info.axes = {true, false, false};
  return info;
}

cv::Mat decode(const PlotFigure& figure) {
  return cv::imdecode(
      cv::Mat(1, static_cast<int>(figure.png.size()), CV_8UC1, const_cast<std::uint8_t*>(figure.png.data())),
      cv::IMREAD_COLOR);
}

double distance(const cv::Vec3b& bgr, const Rgb& rgb) {
  const double db = bgr[0] - rgb[2], dg = bgr[1] - rgb[1], dr = bgr[2] - rgb[0];
  return std::sqrt(db * db + dg * dg + dr * dr);
}

constexpr double kSameColour = 40.0;

const PlotLegendEntry& entry(const PlotPanel& panel, const std::string& label) {
  for (const PlotLegendEntry& e : panel.legend)
    if (e.label == label) return e;
  ADD_FAILURE() << "no legend entry '" << label << "' in panel " << panel.title;
  static const PlotLegendEntry none;
  return none;
}

std::vector<std::string> labels(const PlotPanel& panel) {
  std::vector<std::string> out;
  for (const PlotLegendEntry& e : panel.legend) out.push_back(e.label);
  return out;
}

// The row of column `col` inside the panel whose colour is nearest `rgb`, -1 if none is close.
int colour_row(const cv::Mat& img, const PlotPanel& panel, int col, const Rgb& rgb) {
  int best_row = -1;
  double best = kSameColour;
  for (int row = panel.top_px; row < panel.top_px + panel.height_px; ++row) {
    const double d = distance(img.at<cv::Vec3b>(row, col), rgb);
    if (d < best) {
      best = d;
      best_row = row;
    }
  }
  return best_row;
}

bool has_colour_near(const cv::Mat& img, int row, int col, const Rgb& rgb, int radius) {
  for (int r = row - radius; r <= row + radius; ++r)
    for (int c = col - radius; c <= col + radius; ++c)
      if (r >= 0 && c >= 0 && r < img.rows && c < img.cols && distance(img.at<cv::Vec3b>(r, c), rgb) < kSameColour)
        return true;
  return false;
}

int count_colour(const cv::Mat& img, const PlotPanel& panel, const Rgb& rgb) {
  int n = 0;
  for (int row = panel.top_px; row < panel.top_px + panel.height_px; ++row)
    for (int col = panel.left_px; col < panel.left_px + panel.width_px; ++col)
      n += distance(img.at<cv::Vec3b>(row, col), rgb) < kSameColour;
  return n;
}

int round_px(double v) { return static_cast<int>(std::lround(v)); }

TEST(PlotSignals, ParsesTheRouteNames) {
  EXPECT_THAT(parse_plot_signals("tip,u"), ElementsAre(PlotSignal::kTip, PlotSignal::kU));
  EXPECT_THAT(
      parse_plot_signals("delta, theta,pressure,u,tip,u"),
      ElementsAre(PlotSignal::kDelta, PlotSignal::kTheta, PlotSignal::kPressure, PlotSignal::kU, PlotSignal::kTip));
  try {
    parse_plot_signals("tip,speed");
    FAIL() << "no exception";
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), HasSubstr("unknown signal 'speed'"));
    EXPECT_THAT(e.what(), HasSubstr("tip, u, pressure, theta, delta"));
  }
  EXPECT_THROW(parse_plot_signals(""), std::invalid_argument);
  EXPECT_THROW(parse_plot_signals("tip,,u"), std::invalid_argument);
}

TEST(PlotAccumulator, KeepsMinMaxFirstLastOfEveryBin) {
  constexpr int kColumns = 97;
  constexpr int kSamples = 50'000;
  const double t1_s = (kSamples - 1) * kDt_s;
  PlotAccumulator acc(0.0, t1_s, kColumns);
  struct Expected {
    std::vector<float> values;
  };
  std::vector<Expected> expected(kColumns);
  std::mt19937 rng(7);
  std::normal_distribution<double> noise(0.0, 1e-3);
  double x = 0.0;
  for (int i = 0; i < kSamples; ++i) {
    control::Sample s;
    s.t_s = i * kDt_s;
    x += noise(rng);
    s.tip_m.x() = x;
    acc.add(s);
    const int column = std::min(kColumns - 1, static_cast<int>(s.t_s * kColumns / t1_s));
    expected[column].values.push_back(static_cast<float>(x));
  }
  EXPECT_EQ(acc.samples(), kSamples);
  for (int c = 0; c < kColumns; ++c) {
    const auto& v = expected[c].values;
    ASSERT_FALSE(v.empty());
    const PlotAccumulator::Bin& bin = acc.bin(PlotAccumulator::tip_signal(0), c);
    const auto [lo, hi] = std::minmax_element(v.begin(), v.end());
    EXPECT_EQ(bin.min, *lo) << c;
    EXPECT_EQ(bin.max, *hi) << c;
    EXPECT_EQ(bin.first, v.front()) << c;
    EXPECT_EQ(bin.last, v.back()) << c;
    EXPECT_EQ(bin.max_after_min, std::distance(v.begin(), std::max_element(v.begin(), v.end())) >
                                     std::distance(v.begin(), std::min_element(v.begin(), v.end())))
        << c;
  }
  // No true tip was logged: those bins stay empty.
  EXPECT_FALSE(acc.has_true_tip());
  EXPECT_TRUE(acc.bin(PlotAccumulator::true_tip_signal(0), 0).empty());
}

TEST(PlotAccumulator, ClampsOutOfRangeTimesAndSkipsNonFinite) {
  PlotAccumulator acc(1.0, 2.0, 10);
  control::Sample s;
  s.t_s = 0.0;
  s.tip_m.x() = -1.0;
  acc.add(s);
  s.t_s = 5.0;
  s.tip_m.x() = 3.0;
  acc.add(s);
  s.t_s = std::nan("");
  acc.add(s);
  s.t_s = 1.5;
  s.tip_m.x() = std::nan("");
  acc.add(s);
  EXPECT_EQ(acc.samples(), 3);
  EXPECT_EQ(acc.bin(PlotAccumulator::tip_signal(0), 0).min, -1.0f);
  EXPECT_EQ(acc.bin(PlotAccumulator::tip_signal(0), 9).max, 3.0f);
  EXPECT_TRUE(acc.bin(PlotAccumulator::tip_signal(0), 5).empty());
  EXPECT_FALSE(acc.bin(PlotAccumulator::target_signal(0), 5).empty());
}

TEST(PlotAccumulator, KeepsOnlyTheSignalsAskedFor) {
  const PlotSignal tip_only[] = {PlotSignal::kTip};
  PlotAccumulator acc(0.0, 1.0, 10, tip_only);
  acc.add(step_sample(500));
  EXPECT_TRUE(acc.keeps(PlotSignal::kTip));
  EXPECT_FALSE(acc.keeps(PlotSignal::kU));
  EXPECT_FALSE(acc.bin(PlotAccumulator::tip_signal(0), 5).empty());
  EXPECT_TRUE(acc.bin(PlotAccumulator::fma_signal(0, FmaSignal::kU), 5).empty());
  EXPECT_NO_THROW(render_plot(acc, x_only("tip"), PlotOptions{.signals = {PlotSignal::kTip}}));
  try {
    render_plot(acc, x_only("tip"));  // tip and u
    FAIL() << "no exception";
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), HasSubstr("accumulated without signal 'u'"));
  }
}

TEST(PlotAccumulator, BytesGiveBackTheSameAccumulatorAndTheSameFigure) {
  const PlotAccumulator acc = step_trial(10.0, kTau_s, 2000);
  const std::vector<std::uint8_t> bytes = acc.to_bytes();
  const std::optional<PlotAccumulator> back = PlotAccumulator::from_bytes(bytes);
  ASSERT_TRUE(back);
  EXPECT_EQ(back->samples(), acc.samples());
  EXPECT_EQ(back->columns(), 2000);
  EXPECT_EQ(back->t1_s(), acc.t1_s());
  for (int c = 0; c < 2000; c += 97) {
    EXPECT_EQ(back->bin(PlotAccumulator::tip_signal(0), c).min, acc.bin(PlotAccumulator::tip_signal(0), c).min);
    EXPECT_EQ(back->bin(PlotAccumulator::tip_signal(0), c).last, acc.bin(PlotAccumulator::tip_signal(0), c).last);
  }
  EXPECT_EQ(render_plot(*back, x_only("step")).png, render_plot(acc, x_only("step")).png);
  // anything else is refused, not misread
  EXPECT_FALSE(PlotAccumulator::from_bytes(std::span(bytes).first(bytes.size() - 1)));
  std::vector<std::uint8_t> other = bytes;
  other[0] ^= 0xFF;  // another layout's magic
  EXPECT_FALSE(PlotAccumulator::from_bytes(other));
  EXPECT_FALSE(PlotAccumulator::from_bytes({}));
}

TEST(RenderPlot, StepResponseMovesFromStartTowardsTarget) {
  const PlotAccumulator acc = step_trial(10.0);
  const PlotFigure figure = render_plot(acc, x_only("step"));
  const cv::Mat img = decode(figure);
  ASSERT_FALSE(img.empty());
  EXPECT_EQ(img.cols, 1200);
  EXPECT_EQ(img.rows, 800);
  ASSERT_EQ(figure.panels.size(), 2u);
  const PlotPanel& tip = figure.panels[0];
  const PlotPanel& u = figure.panels[1];
  EXPECT_EQ(tip.title, "x (m)");  // a 0.4 m span is drawn in metres
  EXPECT_EQ(u.title, "u (kPa)");
  EXPECT_THAT(labels(tip), ElementsAre("x tip", "x target"));
  EXPECT_THAT(labels(u), ElementsAre("u1"));
  EXPECT_LT(tip.top_px + tip.height_px, u.top_px);  // stacked, tip on top
  EXPECT_EQ(tip.left_px, u.left_px);                // shared time axis
  EXPECT_EQ(tip.width_px, u.width_px);
  EXPECT_LE(tip.y_min, kStart_m);
  EXPECT_GE(tip.y_max, kTarget_m);

  const Rgb tip_rgb = entry(tip, "x tip").rgb;
  const Rgb target_rgb = entry(tip, "x target").rgb;
  EXPECT_TRUE(entry(tip, "x target").dashed);
  EXPECT_GT(distance(cv::Vec3b(tip_rgb[2], tip_rgb[1], tip_rgb[0]), target_rgb), 100.0);

  // The tip's line: at the start on the start value's row, then rising towards the target's row.
  int previous = tip.top_px + tip.height_px;
  for (double t : {0.05, 1.0, 2.0, 4.0, 8.0}) {
    const int col = round_px(tip.column_of(t));
    const int row = colour_row(img, tip, col, tip_rgb);
    ASSERT_GE(row, 0) << "no tip line at t = " << t;
    EXPECT_NEAR(row, tip.row_of(step_x(t)), 3.0) << "t = " << t;
    EXPECT_LT(row, previous) << "t = " << t;
    previous = row;
  }
  EXPECT_NEAR(colour_row(img, tip, tip.left_px, tip_rgb), tip.row_of(kStart_m), 3.0);

  // The target's dashed line on the target's row across the panel, and nowhere else.
  const int target_row = round_px(tip.row_of(kTarget_m));
  int columns_with_target = 0;
  int columns = 0;
  for (int col = tip.left_px + 5; col < tip.left_px + tip.width_px - 5; col += 3) {
    ++columns;
    columns_with_target += has_colour_near(img, target_row, col, target_rgb, 1);
  }
  EXPECT_GT(columns_with_target, columns / 3);
  EXPECT_FALSE(has_colour_near(img, round_px(tip.row_of(0.3)), round_px(tip.column_of(5.0)), target_rgb, 2));
  EXPECT_EQ(count_colour(img, u, target_rgb), 0);

  // u rises in its own panel.
  const Rgb u_rgb = entry(u, "u1").rgb;
  const int u_start = colour_row(img, u, u.left_px, u_rgb);
  const int u_end = colour_row(img, u, round_px(u.column_of(9.5)), u_rgb);
  ASSERT_GE(u_start, 0);
  ASSERT_GE(u_end, 0);
  EXPECT_NEAR(u_start, u.row_of(0.0), 3.0);
  EXPECT_NEAR(u_end, u.row_of(2.0 * (1.0 - std::exp(-9.5 / kTau_s))), 3.0);
}

TEST(RenderPlot, SmallSpansInMillimetres) {
  PlotAccumulator acc(0.0, 1.0, 200);
  for (int i = 0; i <= 1000; ++i) {
    control::Sample s;
    s.t_s = i * kDt_s;
    s.tip_m = control::Vec3(0.01 * s.t_s, 0.02, -0.005 * s.t_s);
    s.target_m = control::Vec3(0.01, 0.02, -0.005);
    acc.add(s);
  }
  FigureInfo info;
  info.axes = {true, false, true};
  const PlotFigure figure =
      render_plot(acc, info, PlotOptions{.width_px = 800, .height_px = 600, .signals = {PlotSignal::kTip}});
  ASSERT_EQ(figure.panels.size(), 2u);
  EXPECT_EQ(figure.panels[0].title, "x (mm)");
  EXPECT_EQ(figure.panels[1].title, "z (mm)");
  EXPECT_EQ(figure.panels[0].unit_scale, 1000.0);
  EXPECT_NEAR(figure.panels[0].y_max, 10.0, 1.0);  // axis values in mm
  const cv::Mat img = decode(figure);
  EXPECT_EQ(img.cols, 800);
  EXPECT_EQ(img.rows, 600);
}

TEST(RenderPlot, OneSampleSpikeSurvivesDecimation) {
  constexpr int kSamples = 200'000;
  constexpr std::int64_t kSpike = 100'000;
  constexpr double kSpike_m = 0.9;
  PlotAccumulator acc(0.0, (kSamples - 1) * kDt_s);
  for (std::int64_t i = 0; i < kSamples; ++i) {
    control::Sample s;
    s.t_s = static_cast<double>(i) * kDt_s;
    s.tip_m = control::Vec3(i == kSpike ? kSpike_m : kTarget_m, 0.0, 0.0);
    s.target_m = control::Vec3(kTarget_m, 0.0, 0.0);
    acc.add(s);
  }
  const PlotFigure figure = render_plot(acc, x_only("spike"), PlotOptions{.signals = {PlotSignal::kTip}});
  const cv::Mat img = decode(figure);
  const PlotPanel& tip = figure.panels.at(0);
  EXPECT_GE(tip.y_max, kSpike_m);
  const Rgb tip_rgb = entry(tip, "x tip").rgb;
  const int col = round_px(tip.column_of(kSpike * kDt_s));
  // A vertical line from the baseline up to the spike's row in the spike's column.
  for (double v = 0.55; v <= 0.86; v += 0.05) {
    EXPECT_TRUE(has_colour_near(img, round_px(tip.row_of(v)), col, tip_rgb, 1)) << "value " << v;
  }
  // ... and only there.
  const int spike_row = round_px(tip.row_of(0.8));
  for (int c = tip.left_px; c < tip.left_px + tip.width_px; ++c) {
    if (std::abs(c - col) <= 3) continue;
    ASSERT_FALSE(has_colour_near(img, spike_row, c, tip_rgb, 0)) << "column " << c;
  }
}

TEST(RenderPlot, EverySignalWithTwoFmas) {
  PlotAccumulator acc(0.0, 5.0, 1600);
  for (int i = 0; i <= 5000; ++i) {
    control::Sample s;
    s.t_s = i * kDt_s;
    s.fmas = 2;
    s.tip_m = control::Vec3(0.01 * std::sin(s.t_s), 0.03, 0.005 * std::cos(s.t_s));
    s.target_m = control::Vec3(0.01, 0.03, 0.005);
    s.has_true_tip = true;
    s.true_tip_m = s.tip_m + control::Vec3(1e-4, 0.0, 0.0);
    for (int j = 0; j < 2; ++j) {
      s.command[j].u = 50.0 * (j + 1) * s.t_s;
      for (int k = 0; k < 3; ++k) s.command[j].pressure_kpa[k] = 10.0 * k + j * s.t_s;
      s.fma[j].theta_rad = 0.1 * (j + 1) * s.t_s;
      s.fma[j].theta_hat_rad = 0.5;
      s.fma[j].delta_hat = -2.0 * s.t_s + j;
    }
    acc.add(s);
  }
  FigureInfo info;
  info.name = "two";
  const PlotOptions options{
      .width_px = 1600, .height_px = 1400, .signals = parse_plot_signals("tip,u,pressure,theta,delta")};
  const PlotFigure figure = render_plot(acc, info, options);
  const cv::Mat img = decode(figure);
  ASSERT_EQ(figure.panels.size(), 7u);
  EXPECT_EQ(figure.panels[0].title, "x (mm)");
  EXPECT_THAT(labels(figure.panels[0]), ElementsAre("x tip", "x true", "x target"));
  EXPECT_THAT(labels(figure.panels[3]), ElementsAre("u1", "u2"));
  EXPECT_THAT(labels(figure.panels[4]), ElementsAre("p11", "p12", "p13", "p21", "p22", "p23"));
  EXPECT_THAT(labels(figure.panels[5]), ElementsAre("theta1", "theta_hat1", "theta2", "theta_hat2"));
  EXPECT_THAT(labels(figure.panels[6]), ElementsAre("delta_hat1", "delta_hat2"));
  EXPECT_EQ(figure.panels[4].title, "pressure (kPa)");
  EXPECT_EQ(figure.panels[5].title, "theta (rad)");
  for (const PlotPanel& panel : figure.panels) {
    EXPECT_GE(panel.height_px, 60) << panel.title;
    for (const PlotLegendEntry& e : panel.legend) {
      EXPECT_GT(count_colour(img, panel, e.rgb), 20) << panel.title << ": " << e.label;
    }
  }
}

TEST(RenderPlot, IdenticalTrueTipIsNotDrawnTwice) {
  PlotAccumulator acc(0.0, 1.0, 100);
  for (int i = 0; i <= 1000; ++i) {
    control::Sample s = step_sample(i);
    s.has_true_tip = true;
    s.true_tip_m = s.tip_m;
    acc.add(s);
  }
  const PlotFigure figure = render_plot(acc, x_only("ideal"), PlotOptions{.signals = {PlotSignal::kTip}});
  EXPECT_THAT(labels(figure.panels.at(0)), ElementsAre("x tip", "x target"));
}

TEST(RenderPlot, BadOptionsThrow) {
  const PlotAccumulator acc = step_trial(1.0);
  const FigureInfo info = x_only("bad");
  auto message = [&](const PlotOptions& o) -> std::string {
    try {
      render_plot(acc, info, o);
    } catch (const std::invalid_argument& e) {
      return e.what();
    }
    return "";
  };
  EXPECT_THAT(message({.width_px = 319}), HasSubstr("width must be 320..4000 px, got 319"));
  EXPECT_THAT(message({.width_px = 4001}), HasSubstr("got 4001"));
  EXPECT_THAT(message({.height_px = 100}), HasSubstr("height must be 320..4000 px, got 100"));
  EXPECT_THAT(message({.signals = {}}), HasSubstr("signals"));
  try {
    render_plot(acc, FigureInfo{},
                {.width_px = 400, .height_px = 320, .signals = parse_plot_signals("tip,u,pressure,theta,delta")});
    FAIL() << "no exception";
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), HasSubstr("height 320 px is too small for 7 panels"));
  }
  FigureInfo no_axes = info;
  no_axes.axes = {false, false, false};
  EXPECT_THROW(render_plot(acc, no_axes, PlotOptions{.signals = {PlotSignal::kTip}}), std::invalid_argument);

  const PlotAccumulator empty(0.0, 1.0);
  try {
    render_plot(empty, info);
    FAIL() << "no exception";
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), HasSubstr("'bad' has no samples"));
  }
  EXPECT_THROW(PlotAccumulator(1.0, 0.0), std::invalid_argument);
  EXPECT_THROW(PlotAccumulator(0.0, std::nan("")), std::invalid_argument);
  EXPECT_THROW(PlotAccumulator(0.0, 1.0, 0), std::invalid_argument);
  const PlotTrial one[] = {{&acc, info}};
  EXPECT_THROW(render_comparison(one, "one"), std::invalid_argument);
}

TEST(RenderPlot, SmallestAndLargestSizes) {
  const PlotAccumulator acc = step_trial(2.0);
  for (const auto& [w, h] : {std::pair{320, 320}, std::pair{4000, 4000}, std::pair{4000, 320}}) {
    const PlotFigure figure = render_plot(acc, x_only("sizes"), PlotOptions{.width_px = w, .height_px = h});
    const cv::Mat img = decode(figure);
    EXPECT_EQ(img.cols, w);
    EXPECT_EQ(img.rows, h);
    for (const PlotPanel& p : figure.panels) {
      EXPECT_GT(p.width_px, w / 2);
      EXPECT_GE(p.top_px, 0);
      EXPECT_LE(p.top_px + p.height_px, h);
    }
  }
}

TEST(RenderComparison, BothTrialsInTheirOwnColours) {
  const PlotAccumulator slow = step_trial(10.0, 3.0);
  const PlotAccumulator fast = step_trial(10.0, 0.7);
  const PlotTrial trials[] = {{&slow, x_only("integral")}, {&fast, x_only("rbfnn")}};
  const PlotFigure figure = render_comparison(trials, "step: integral vs rbfnn");
  const cv::Mat img = decode(figure);
  ASSERT_EQ(figure.panels.size(), 2u);
  const PlotPanel& tip = figure.panels[0];
  EXPECT_THAT(labels(tip), ElementsAre("x tip integral", "x tip rbfnn", "x target"));
  EXPECT_THAT(labels(figure.panels[1]), ElementsAre("u1 integral", "u1 rbfnn"));
  const Rgb a = entry(tip, "x tip integral").rgb;
  const Rgb b = entry(tip, "x tip rbfnn").rgb;
  EXPECT_GT(distance(cv::Vec3b(a[2], a[1], a[0]), b), 100.0);
  EXPECT_GT(count_colour(img, tip, a), 300);
  EXPECT_GT(count_colour(img, tip, b), 300);
  // At t = 1.5 s the fast trial is higher up (nearer the target) than the slow one.
  const int col = round_px(tip.column_of(1.5));
  const int row_a = colour_row(img, tip, col, a);
  const int row_b = colour_row(img, tip, col, b);
  EXPECT_NEAR(row_a, tip.row_of(step_x(1.5, 3.0)), 3.0);
  EXPECT_NEAR(row_b, tip.row_of(step_x(1.5, 0.7)), 3.0);
  EXPECT_LT(row_b, row_a);
}

TEST(RenderComparison, DifferentTargetsAndDurations) {
  const PlotAccumulator a = step_trial(4.0);
  PlotAccumulator b(0.0, 8.0, 400);
  for (int i = 0; i <= 8000; ++i) {
    control::Sample s = step_sample(i);
    s.target_m.x() = 0.4;
    b.add(s);
  }
  const PlotTrial trials[] = {{&a, x_only("A")}, {&b, x_only("B")}};
  const PlotFigure figure = render_comparison(trials, "", PlotOptions{.signals = {PlotSignal::kTip}});
  const PlotPanel& tip = figure.panels.at(0);
  EXPECT_THAT(labels(tip), ElementsAre("x tip A", "x tip B", "x target A", "x target B"));
  EXPECT_EQ(tip.t0_s, 0.0);
  EXPECT_EQ(tip.t1_s, 8.0);
}

// The paper's Fig. 3 with both estimators on the same axes. With SOFTARM_PLOT_EXAMPLE=FILE the
// figure is also written there (docs/paper-fig3.png itself comes from scripts/figures.sh).
TEST(RenderComparison, PaperFig3BothEstimators) {
  const control::Preset preset = *control::find_preset("paper-sim");
  std::vector<PlotAccumulator> data;
  std::vector<FigureInfo> infos;
  data.reserve(2);
  for (const char* estimator : {"integral", "rbfnn"}) {
    const SimulateOptions o =
        parse_simulate({"--preset", "paper-sim", "--estimator", estimator, "--target", "0.5", "--duration", "150",
                        "--force", "75,0.01,0,0", "--plot", "paper-fig3.png"});
    RunSpec spec;
    spec.preset = preset;
    spec.estimator = o.estimator;
    spec.rbfnn = preset.rbfnn_default;
    spec.target_m = checked_target(preset, *o.target).target_m;
    spec.duration_s = o.duration_s;
    spec.force = ForceEvent{o.force->t0_s, o.force->force_n};
    SimulatedRun run(spec);
    PlotAccumulator& acc = data.emplace_back(0.0, spec.duration_s);
    control::Sample sample;
    while (!run.done()) {
      run.step(sample);
      acc.add(sample);
    }
    FigureInfo info = simulate_trial_info(o, preset);
    info.name = info.estimator;  // the legend names the estimator
    infos.push_back(info);
  }
  const PlotTrial trials[] = {{&data[0], infos[0]}, {&data[1], infos[1]}};
  const PlotFigure figure =
      render_comparison(trials, "paper-fig3: paper-sim, x* = 0.5, F = 0.01 N on the tip from t = 75 s");
  if (const char* path = std::getenv("SOFTARM_PLOT_EXAMPLE")) {
    std::ofstream out(path, std::ios::binary);
    out.write(reinterpret_cast<const char*>(figure.png.data()), static_cast<std::streamsize>(figure.png.size()));
    ASSERT_TRUE(out.good()) << path;
  }
  const cv::Mat img = decode(figure);
  ASSERT_EQ(figure.panels.size(), 2u);
  const PlotPanel& x = figure.panels[0];
  EXPECT_EQ(x.title, "x (m)");
  EXPECT_EQ(figure.panels[1].title, "u (model units)");
  EXPECT_THAT(labels(x), ElementsAre("x tip integral", "x tip rbfnn (default)", "x target"));
  EXPECT_EQ(x.t1_s, 150.0);
  EXPECT_LE(x.y_min, 0.0);
  EXPECT_GE(x.y_max, 0.55);  // the integral observer overshoots (by 53 % without anti-windup, paper-sim's default)
  for (const PlotLegendEntry& e : x.legend) EXPECT_GT(count_colour(img, x, e.rgb), 300) << e.label;
  // The integral observer's overshoot peak stands out above the RBFNN's line.
  int peak = 0;
  for (int c = 0; c < data[0].columns(); ++c)
    if (data[0].bin(PlotAccumulator::tip_signal(0), c).max > data[0].bin(PlotAccumulator::tip_signal(0), peak).max)
      peak = c;
  const double peak_m = data[0].bin(PlotAccumulator::tip_signal(0), peak).max;
  EXPECT_GT(peak_m, 0.55);
  const int col = round_px(x.column_of(data[0].bin_time_s(peak)));
  const int integral_row = colour_row(img, x, col, x.legend[0].rgb);
  EXPECT_NEAR(integral_row, x.row_of(peak_m), 3.0);
  EXPECT_FALSE(has_colour_near(img, integral_row, col, x.legend[1].rgb, 3));
  // Settled on the target's row before the force acts (the RBFNN's line, drawn last, on top).
  const int target_row = round_px(x.row_of(kTarget_m));
  bool on_target = false;
  for (double t = 60.0; t < 72.0; t += 0.25)
    on_target = on_target || has_colour_near(img, target_row, round_px(x.column_of(t)), x.legend[1].rgb, 1);
  EXPECT_TRUE(on_target);
}

std::filesystem::path temp_file(const std::string& name) {
  return std::filesystem::temp_directory_path() / ("softarm_plot_test_" + std::to_string(::getpid()) + "_" + name);
}

TEST(SimulatePlot, CommandLineTakesAFile) {
  EXPECT_EQ(parse_simulate({"--plot", "fig.png"}).plot, "fig.png");
  EXPECT_THAT(simulate_usage(), HasSubstr("--plot FILE"));
}

TEST(SimulatePlot, WritesThePngOfTheRun) {
  const std::filesystem::path path = temp_file("paper-sim.png");
  SimulateOptions o = parse_simulate({"--preset", "paper-sim", "--target", "0.5", "--duration", "4", "--force",
                                      "2,0.01,0,0", "--quiet", "--plot", path.string()});
  ASSERT_EQ(run_simulate(o), 0);
  std::ifstream file(path, std::ios::binary);
  const std::vector<std::uint8_t> bytes((std::istreambuf_iterator<char>(file)), std::istreambuf_iterator<char>());
  std::filesystem::remove(path);
  ASSERT_GT(bytes.size(), 1000u);
  const cv::Mat img = cv::imdecode(bytes, cv::IMREAD_COLOR);
  ASSERT_FALSE(img.empty());
  EXPECT_EQ(img.cols, kDefaultPlotWidth_px);
  EXPECT_EQ(img.rows, kDefaultPlotHeight_px);

  const control::Preset preset = *control::find_preset("paper-sim");
  const FigureInfo info = simulate_trial_info(o, preset);
  EXPECT_EQ(info.name, path.stem().string());
  EXPECT_EQ(info.estimator, "integral");
  EXPECT_EQ(info.axes, (std::array<bool, 3>{true, false, false}));
  ASSERT_EQ(info.events.size(), 1u);
  EXPECT_EQ(info.events[0].t_s, 2.0);
}

TEST(SimulatePlot, UnwritablePathFailsBeforeTheRun) {
  SimulateOptions o = parse_simulate({"--duration", "1000", "--quiet", "--plot", "/nonexistent-dir/x.png"});
  try {
    run_simulate(o);
    FAIL() << "no exception";
  } catch (const CliError& e) {
    EXPECT_THAT(e.what(), HasSubstr("cannot write '/nonexistent-dir/x.png'"));
  }
}

}  // namespace
}  // namespace softarm::server
