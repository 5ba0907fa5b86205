// The PNG figure of a 1M-sample trial (SPEC §9: <= 200 ms, min/max decimation per pixel column):
// every sample through the PlotAccumulator one at a time, as a DB cursor or the simulation feeds
// it, then render + PNG encode. Counters split the time: accumulate_ms, render_encode_ms.
#include <benchmark/benchmark.h>

#include <chrono>
#include <cmath>
#include <random>
#include <vector>

#include "server/plot.hpp"

namespace softarm {
namespace {

constexpr int kSamples = 1'000'000;
constexpr double kDt_s = 1e-3;

// A noisy two-FMA trial (fma-2-like: three regulated coordinates in millimetres, tracker noise),
// kept as plain arrays so feeding a sample costs a few loads, not the trial's generation.
struct SyntheticTrial {
  std::vector<float> x, y, z, noise_x, noise_y, noise_z, u1, u2;

  SyntheticTrial() {
    for (auto* v : {&x, &y, &z, &noise_x, &noise_y, &noise_z, &u1, &u2}) v->resize(kSamples);
    std::mt19937 rng(3);
    std::normal_distribution<float> noise(0.0f, 1e-4f);
    for (int i = 0; i < kSamples; ++i) {
      const double t = i * kDt_s;
      const double phase = std::fmod(t, 100.0);  // a new step every 100 s
      const double settle = 1.0 - std::exp(-phase / 2.0) * std::cos(phase);
      x[i] = static_cast<float>(0.012 * settle);
      y[i] = static_cast<float>(0.03 + 0.004 * settle);
      z[i] = static_cast<float>(0.006 * settle);
      noise_x[i] = noise(rng);
      noise_y[i] = noise(rng);
      noise_z[i] = noise(rng);
      u1[i] = static_cast<float>(120.0 * settle);
      u2[i] = static_cast<float>(60.0 * settle + 10.0 * std::sin(t));
    }
  }

  void fill(int i, control::Sample& s) const {
    s.seq = i;
    s.t_s = i * kDt_s;
    s.true_tip_m = control::Vec3(x[i], y[i], z[i]);
    s.tip_m = s.true_tip_m + control::Vec3(noise_x[i], noise_y[i], noise_z[i]);
    const float u[2] = {u1[i], u2[i]};
    for (int j = 0; j < 2; ++j) {
      s.command[j].u = u[j];
      s.command[j].pressure_kpa = {u[j], 0.5 * u[j], 0.0};
      s.fma[j].theta_rad = 0.01 * u[j];
      s.fma[j].theta_hat_rad = 1.2;
      s.fma[j].delta_hat = 100.0 - u[j];
    }
  }
};

const SyntheticTrial& trial() {
  static const SyntheticTrial t;
  return t;
}

// Arg 0: the default figure (tip x, y, z + u); 1: every signal (7 panels, 1600x1400).
void BM_PlotPng1M(benchmark::State& state) {
  const SyntheticTrial& data = trial();
  server::PlotOptions options;
  if (state.range(0) == 1) {
    options.width_px = 1600;
    options.height_px = 1400;
    options.signals = server::parse_plot_signals("tip,u,pressure,theta,delta");
  }
  server::FigureInfo info;
  info.name = "bench";
  info.preset = "fma-2";
  info.estimator = "integral";
  control::Sample sample;
  sample.fmas = 2;
  sample.mode = control::Mode::kRunning;
  sample.has_true_tip = true;
  sample.target_m = control::Vec3(0.012, 0.034, 0.006);
  using Clock = std::chrono::steady_clock;
  double accumulate_s = 0.0;
  double render_s = 0.0;
  std::size_t png_bytes = 0;
  for (auto _ : state) {
    const auto start = Clock::now();
    server::PlotAccumulator acc(0.0, (kSamples - 1) * kDt_s, options.width_px, options.signals);
    for (int i = 0; i < kSamples; ++i) {
      data.fill(i, sample);
      acc.add(sample);
    }
    const auto accumulated = Clock::now();
    const server::PlotFigure figure = server::render_plot(acc, info, options);
    const auto rendered = Clock::now();
    benchmark::DoNotOptimize(figure.png.data());
    accumulate_s += std::chrono::duration<double>(accumulated - start).count();
    render_s += std::chrono::duration<double>(rendered - accumulated).count();
    png_bytes = figure.png.size();
  }
  state.SetLabel(state.range(0) == 1 ? "all signals 1600x1400" : "tip+u 1200x800");
  state.counters["accumulate_ms"] = benchmark::Counter(accumulate_s * 1e3, benchmark::Counter::kAvgIterations);
  state.counters["render_encode_ms"] = benchmark::Counter(render_s * 1e3, benchmark::Counter::kAvgIterations);
  state.counters["png_kB"] = static_cast<double>(png_bytes) / 1024.0;
}
BENCHMARK(BM_PlotPng1M)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->UseRealTime();

// Feeding alone (the arrays into a Sample, no accumulator): what accumulate_ms includes besides add().
void BM_PlotFeedOnly1M(benchmark::State& state) {
  const SyntheticTrial& data = trial();
  control::Sample sample;
  sample.fmas = 2;
  for (auto _ : state) {
    for (int i = 0; i < kSamples; ++i) {
      data.fill(i, sample);
      benchmark::DoNotOptimize(sample);
    }
  }
}
BENCHMARK(BM_PlotFeedOnly1M)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace
}  // namespace softarm

BENCHMARK_MAIN();
