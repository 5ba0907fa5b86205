// `paper-fig3` end to end: 150 s at 1 kHz, plant + controller + sample, as `softarm simulate`
// runs it without the CSV. Budget SPEC §9: >= 1000x faster than real time (issue: >= 300x).
#include <benchmark/benchmark.h>

#include "control/presets.hpp"
#include "server/simulation.hpp"

namespace softarm {
namespace {

void BM_PaperFig3(benchmark::State& state) {
  server::RunSpec spec;
  spec.preset = *control::find_preset("paper-sim");
  spec.estimator = state.range(0) ? control::EstimatorKind::kRbfnn : control::EstimatorKind::kIntegral;
  spec.target_m = control::Vec3(0.5, 0.0, 0.0);
  spec.duration_s = 150.0;
  spec.force = server::ForceEvent{75.0, control::Vec3(0.01, 0.0, 0.0)};
  double sim_s = 0.0;
  for (auto _ : state) {
    server::SimulatedRun run(spec);
    control::Sample sample;
    while (!run.done()) run.step(sample);
    benchmark::DoNotOptimize(sample);
    sim_s += spec.duration_s;
  }
  state.SetLabel(state.range(0) ? "rbfnn" : "integral");
  // realtime factor = simulated seconds per wall second
  state.counters["realtime_factor"] = benchmark::Counter(sim_s, benchmark::Counter::kIsRate);
}
BENCHMARK(BM_PaperFig3)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace
}  // namespace softarm

BENCHMARK_MAIN();
