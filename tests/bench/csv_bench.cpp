// CSV export of logged samples (db::CsvWriter) into a sink that only counts bytes, so the figure
// is the formatting and buffering cost alone. Rows are 2-FMA samples recorded from a real fma-2
// run (full-precision numbers, tracker noise), cycled. Budget SPEC §9: >= 500k rows/s.
#include <benchmark/benchmark.h>

#include <cstdint>
#include <ostream>
#include <streambuf>
#include <vector>

#include "control/kinematics.hpp"
#include "control/presets.hpp"
#include "db/sample_columns.hpp"
#include "server/simulation.hpp"

namespace softarm {
namespace {

// Discards what it is given and counts the bytes.
class CountingBuf : public std::streambuf {
 public:
  std::int64_t bytes() const noexcept { return bytes_; }

 protected:
  int_type overflow(int_type c) override {
    if (!traits_type::eq_int_type(c, traits_type::eof())) ++bytes_;
    return traits_type::not_eof(c);
  }
  std::streamsize xsputn(const char*, std::streamsize n) override {
    bytes_ += n;
    return n;
  }

 private:
  std::int64_t bytes_ = 0;
};

// One second of fma-2 towards a target in the workspace: 1000 samples mid-transient.
std::vector<control::Sample> recorded_samples() {
  server::RunSpec spec;
  spec.preset = *control::find_preset("fma-2");
  control::JointVars q;
  q.theta_rad = {0.6, 0.3};
  q.phi_rad = {0.4, 0.0};
  spec.target_m = control::tip_position(control::chain_model(spec.preset), q);
  spec.duration_s = 1.0;
  server::SimulatedRun run(spec);
  std::vector<control::Sample> samples;
  samples.reserve(static_cast<std::size_t>(run.ticks()));
  control::Sample s;
  while (!run.done()) {
    run.step(s);
    samples.push_back(s);
  }
  return samples;
}

void BM_CsvExport(benchmark::State& state) {
  const std::vector<control::Sample> samples = recorded_samples();
  CountingBuf sink;
  std::ostream out(&sink);
  std::int64_t rows = 0;
  {
    db::CsvWriter writer(out, 2, true);
    writer.header();
    std::size_t i = 0;
    control::Sample row = samples[0];
    for (auto _ : state) {
      const control::Sample& recorded = samples[i];
      row = recorded;
      row.seq = rows;  // seq keeps counting, as in a long trial
      row.t_s = static_cast<double>(rows) * 0.001;
      writer.row(row);
      ++rows;
      if (++i == samples.size()) i = 0;
    }
    writer.flush();
  }
  state.SetItemsProcessed(rows);
  state.SetBytesProcessed(sink.bytes());
  state.counters["bytes_per_row"] = rows > 0 ? static_cast<double>(sink.bytes()) / static_cast<double>(rows) : 0.0;
  state.SetLabel("fma-2 rows, 31 columns");
}
BENCHMARK(BM_CsvExport);

}  // namespace
}  // namespace softarm

BENCHMARK_MAIN();
