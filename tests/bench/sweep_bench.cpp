// `softarm sweep` throughput and per-run overhead (issue 11: overhead without the simulation
// itself < 5 ms). The overhead is a run of one control tick (run_sweep_case: plant, controller,
// target check, scoring), and its parts; the throughput runs the same sweep on 1 worker and on
// all cores in one iteration, so the speed-up compares runs made under the same machine load.
#include <benchmark/benchmark.h>

#include <chrono>
#include <thread>

#include "control/presets.hpp"
#include "control/regulator.hpp"
#include "hardware/sim_plant.hpp"
#include "server/simulation.hpp"
#include "server/sweep.hpp"
#include "tests/closed_loop/model_tip.hpp"

namespace softarm {
namespace {

const char* kPresets[] = {"fma-1", "fma-2"};

control::Preset preset_of(const benchmark::State& state) { return *control::find_preset(kPresets[state.range(0)]); }

server::SweepRun target_run(const control::Preset& preset) {
  server::SweepRun run;
  run.target_m = preset.fmas == 2 ? testing::model_tip(preset, 0.5, 0.5, 0.5) : testing::model_tip(preset, 0.6, 0.4);
  return run;
}

// One run of a single tick: everything a run costs besides its simulated seconds.
void BM_SweepRunOverhead(benchmark::State& state) {
  server::SweepSettings settings;
  settings.preset = preset_of(state);
  settings.duration_s = settings.preset.control_period_s;
  const server::SweepRun run = target_run(settings.preset);
  for (auto _ : state) {
    server::SweepResult r = server::run_sweep_case(settings, run);
    benchmark::DoNotOptimize(r);
  }
  state.SetLabel(settings.preset.name);
}
BENCHMARK(BM_SweepRunOverhead)->DenseRange(0, 1)->Unit(benchmark::kMillisecond)->UseRealTime();

// Its parts: the MuJoCo plant, the controller (RBFNN input ranges), the target's reach check.
void BM_SweepPartPlant(benchmark::State& state) {
  const control::Preset preset = preset_of(state);
  for (auto _ : state) {
    hardware::SimPlant plant(preset.plant, hardware::Seconds(preset.control_period_s));
    benchmark::DoNotOptimize(plant.model());
  }
  state.SetLabel(preset.name);
}
BENCHMARK(BM_SweepPartPlant)->DenseRange(0, 1)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_SweepPartRegulator(benchmark::State& state) {
  const control::Preset preset = preset_of(state);
  for (auto _ : state) {
    control::Regulator regulator(preset);
    benchmark::DoNotOptimize(regulator);
  }
  state.SetLabel(preset.name);
}
BENCHMARK(BM_SweepPartRegulator)->DenseRange(0, 1)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_SweepPartTargetCheck(benchmark::State& state) {
  const control::Preset preset = preset_of(state);
  const control::Vec3 t = target_run(preset).target_m;
  for (auto _ : state) {
    server::CheckedTarget c = server::checked_target(preset, {t.x(), t.y(), t.z()});
    benchmark::DoNotOptimize(c);
  }
  state.SetLabel(preset.name);
}
BENCHMARK(BM_SweepPartTargetCheck)->DenseRange(0, 1)->Unit(benchmark::kMillisecond)->UseRealTime();

// A 2x4 fma-1 grid, 3 s per run, on 1 worker and then on every core.
void BM_SweepThroughput(benchmark::State& state) {
  server::SweepSettings settings;
  settings.preset = *control::find_preset("fma-1");
  settings.duration_s = 3.0;
  std::vector<server::SweepRun> runs;
  for (double theta : {0.4, 0.9})
    for (double phi : {-0.8, -0.3, 0.3, 0.8}) {
      server::SweepRun run;
      run.index = runs.size();
      run.target_index = static_cast<int>(runs.size());
      run.target_m = testing::model_tip(settings.preset, theta, phi);
      runs.push_back(run);
    }
  const int cores = server::sweep_jobs(0);
  double one_s = 0.0;
  double all_s = 0.0;
  for (auto _ : state) {
    auto t0 = std::chrono::steady_clock::now();
    const auto a = server::run_sweep(settings, runs, 1);
    auto t1 = std::chrono::steady_clock::now();
    const auto b = server::run_sweep(settings, runs, cores);
    auto t2 = std::chrono::steady_clock::now();
    benchmark::DoNotOptimize(a);
    benchmark::DoNotOptimize(b);
    one_s += std::chrono::duration<double>(t1 - t0).count();
    all_s += std::chrono::duration<double>(t2 - t1).count();
  }
  const double n = static_cast<double>(runs.size()) * static_cast<double>(state.iterations());
  state.counters["runs_per_s_jobs1"] = n / one_s;
  state.counters["runs_per_s_all_cores"] = n / all_s;
  state.counters["cores"] = cores;
  state.counters["speedup"] = one_s / all_s;
  state.SetLabel("fma-1 2x4 grid, 3 s per run");
}
BENCHMARK(BM_SweepThroughput)->Unit(benchmark::kMillisecond)->UseRealTime()->Iterations(2);

}  // namespace
}  // namespace softarm

BENCHMARK_MAIN();
