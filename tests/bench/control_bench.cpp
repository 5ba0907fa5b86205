// Controller + estimator update per tick (budget SPEC §9: <= 1 us per FMA), and the simulated
// plant's step per preset, each on a state taken from a real closed-loop run.
#include <benchmark/benchmark.h>

#include "control/controller.hpp"
#include "control/presets.hpp"
#include "control/regulator.hpp"
#include "hardware/sim_plant.hpp"
#include "server/simulation.hpp"

namespace softarm {
namespace {

const char* const kPresets[] = {"paper-sim", "fma-1", "fma-2"};

// A measurement from 2 s into a run towards a target, so the estimators are mid-transient.
struct Scene {
  control::Preset preset;
  control::Measurement measurement;
  std::unique_ptr<control::Regulator> regulator;
};

Scene make_scene(const char* name, control::EstimatorKind kind) {
  Scene scene{*control::find_preset(name), {}, nullptr};
  server::RunSpec spec;
  spec.preset = scene.preset;
  spec.estimator = kind;
  spec.duration_s = 2.0;
  server::SimulatedRun run(spec);
  control::Sample sample;
  while (!run.done()) run.step(sample);
  run.plant().read(hardware::Seconds(2.0), hardware::Seconds(0.001), scene.measurement);
  scene.measurement.period_s = 0.001;
  scene.measurement.fresh = true;
  scene.regulator = std::make_unique<control::Regulator>(scene.preset);
  scene.regulator->reset(scene.measurement);
  scene.regulator->set_estimator(kind);
  return scene;
}

void BM_RegulatorUpdate(benchmark::State& state) {
  const char* name = kPresets[state.range(0)];
  const auto kind = control::kEstimatorKinds[state.range(1)];
  // range(2): a fresh tracker frame every range(2) ticks: 1 is the worst case (every estimator
  // learns from every tick), 25 the Aurora's 40 Hz at 1 kHz.
  const long frame_every = state.range(2);
  Scene scene = make_scene(name, kind);
  control::Command command;
  double t = 2.0;
  long tick = 0;
  for (auto _ : state) {
    t += 0.001;
    scene.measurement.fresh = ++tick % frame_every == 0;
    if (scene.measurement.fresh) scene.measurement.t_s = t;
    scene.regulator->update(scene.measurement, command);
    benchmark::DoNotOptimize(command);
  }
  state.SetLabel(std::string(name) + " " + control::to_string(kind) + (frame_every == 1 ? "" : " 40 Hz frames"));
  // seconds per FMA update (printed with an SI prefix, e.g. 250n = 250 ns)
  state.counters["per_fma"] = benchmark::Counter(static_cast<double>(state.iterations()) * scene.preset.fmas,
                                                 benchmark::Counter::kIsRate | benchmark::Counter::kInvert);
}
BENCHMARK(BM_RegulatorUpdate)->ArgsProduct({{0, 1, 2}, {0, 1}, {1}});
BENCHMARK(BM_RegulatorUpdate)->ArgsProduct({{0, 1, 2}, {2, 3}, {1, 25}});

void BM_IdaPbcLaw(benchmark::State& state) {
  const control::Preset preset = *control::find_preset("fma-1");
  control::IdaPbc law(preset.model, preset.gains);
  double theta = 0.3;
  for (auto _ : state) {
    law.update_estimate(theta, 0.01, 20.0, 0.001);
    benchmark::DoNotOptimize(law.input(theta, 0.01, 0.4));
    theta += 1e-9;
  }
}
BENCHMARK(BM_IdaPbcLaw);

void BM_SimPlantStep(benchmark::State& state) {
  const char* name = kPresets[state.range(0)];
  const control::Preset preset = *control::find_preset(name);
  hardware::SimPlant plant(preset.plant, hardware::Seconds(preset.control_period_s));
  plant.activate();
  control::Command command;
  command.fmas = preset.fmas;
  for (int j = 0; j < preset.fmas; ++j) {
    command.fma[j].u = 20.0;
    command.fma[j].pressure_kpa = {30.0, 10.0, 0.0};
  }
  control::Measurement m;
  double t = 0.0;
  const hardware::Seconds period(preset.control_period_s);
  for (auto _ : state) {
    plant.read(hardware::Seconds(t), period, m);
    plant.write(hardware::Seconds(t), period, command);
    t += preset.control_period_s;
    benchmark::DoNotOptimize(m);
  }
  state.SetLabel(name);
}
BENCHMARK(BM_SimPlantStep)->DenseRange(0, 2);

// write() alone (the MuJoCo substeps of one control period) and read() alone, per preset (was the
// print-only test SimPlantTiming.MicrosecondsPerWrite). CPU time is the figure on a shared
// machine: google benchmark reports it next to wall time.
control::Command sim_command(const control::Preset& preset) {
  control::Command command;
  command.fmas = preset.fmas;
  const bool chambers = preset.plant.regulator.enabled;
  for (int j = 0; j < preset.fmas; ++j) {
    command.fma[j].u = chambers ? 60.0 : 0.5;
    command.fma[j].phi_rad = 0.3;
    command.fma[j].pressure_kpa =
        chambers ? std::array<double, control::kChambers>{60.0, 20.0, 0.0} : std::array<double, control::kChambers>{};
  }
  return command;
}

void BM_SimPlantWrite(benchmark::State& state) {
  const char* name = kPresets[state.range(0)];
  const control::Preset preset = *control::find_preset(name);
  hardware::SimPlant plant(preset.plant, hardware::Seconds(preset.control_period_s));
  plant.activate();
  const control::Command command = sim_command(preset);
  const hardware::Seconds period(preset.control_period_s);
  for (auto _ : state) benchmark::DoNotOptimize(plant.write(hardware::Seconds(plant.time_s()), period, command));
  state.SetLabel(std::string(name) + " " + std::to_string(plant.substeps(period)) + " MuJoCo steps, nv " +
                 std::to_string(plant.model()->nv));
}
BENCHMARK(BM_SimPlantWrite)->DenseRange(0, 2);

void BM_SimPlantRead(benchmark::State& state) {
  const char* name = kPresets[state.range(0)];
  const control::Preset preset = *control::find_preset(name);
  hardware::SimPlant plant(preset.plant, hardware::Seconds(preset.control_period_s));
  plant.activate();
  const hardware::Seconds period(preset.control_period_s);
  for (int k = 0; k < 100; ++k) plant.write(hardware::Seconds(plant.time_s()), period, sim_command(preset));
  control::Measurement m;
  for (auto _ : state) {
    benchmark::DoNotOptimize(plant.read(hardware::Seconds(plant.time_s()), period, m));
    benchmark::DoNotOptimize(m);
  }
  state.SetLabel(name);
}
BENCHMARK(BM_SimPlantRead)->DenseRange(0, 2);

}  // namespace
}  // namespace softarm

BENCHMARK_MAIN();
