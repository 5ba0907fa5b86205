// Loop timing error at 1 kHz: the control loop on the simulated plant against a bare
// sleep_until loop measured in the same run (SPEC §9: no worse than bare + 10 %). Timing error =
// |measured period - 1 ms|, reported as mean, RMS and max over ~2 s of wall time each.
#include <benchmark/benchmark.h>

#include <chrono>
#include <cmath>
#include <thread>

#include "control/presets.hpp"
#include "hardware/sim_plant.hpp"
#include "server/control_loop.hpp"
#include "tests/bench/bare_loop.hpp"

namespace softarm {
namespace {

using Clock = std::chrono::steady_clock;
constexpr auto kRun = std::chrono::seconds(2);

using bench::Jitter;

void report(benchmark::State& state, const Jitter& j) {
  state.counters["mean_us"] = j.n ? 1e6 * j.sum / static_cast<double>(j.n) : 0.0;
  state.counters["rms_us"] = j.n ? 1e6 * std::sqrt(j.square / static_cast<double>(j.n)) : 0.0;
  state.counters["max_us"] = 1e6 * j.max;
  state.counters["periods"] = static_cast<double>(j.n);
}

void BM_BareSleepUntil(benchmark::State& state) {
  Jitter jitter;
  for (auto _ : state) bench::bare_sleep_until_loop(kRun, jitter);
  report(state, jitter);
}
BENCHMARK(BM_BareSleepUntil)->Iterations(1)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_ControlLoop(benchmark::State& state) {
  const char* name = state.range(0) == 0 ? "paper-sim" : (state.range(0) == 1 ? "fma-1" : "fma-2");
  const control::Preset preset = *control::find_preset(name);
  Jitter jitter;
  for (auto _ : state) {
    auto plant = std::make_unique<hardware::SimPlant>(preset.plant, hardware::Seconds(preset.control_period_s));
    hardware::SimPlant* sim = plant.get();
    server::ControlLoop loop(preset, std::move(plant), sim, nullptr, server::LoopOptions{1.0, true, std::nullopt});
    loop.start();
    std::this_thread::sleep_for(kRun);
    const server::LoopState s = loop.state();
    loop.stop();
    jitter.sum = s.jitter_sum_s;
    jitter.square = s.jitter_square_sum_s2;
    jitter.max = s.jitter_max_s;
    jitter.n = s.ticks - 1;
    state.counters["overruns"] = static_cast<double>(s.overruns);
  }
  report(state, jitter);
  state.SetLabel(name);
}
BENCHMARK(BM_ControlLoop)->DenseRange(0, 2)->Iterations(1)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace
}  // namespace softarm

BENCHMARK_MAIN();
