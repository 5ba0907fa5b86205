// The MCAP export's budget (issue 12): a 1 M-sample fma-2 trial from a real SQLite file in at most
// 1 s, against the CSV export of the same trial in the same run as the baseline. The file is
// filled once (not timed); each export goes to a sink that counts bytes. Arguments of
// BM_McapExport: zstd level, chunk KiB, compression thread (0/1), chunk CRC (0/1), tip and target
// once per N ms (0: every sample; the export's default is 20, the live 50 Hz). README "Foxglove and MCAP" has the
// figures and what was chosen.
#include <benchmark/benchmark.h>
#include <sys/resource.h>

#include <cmath>
#include <cstdlib>
#include <memory>
#include <ostream>
#include <streambuf>
#include <string>
#include <thread>

#include "db/database.hpp"
#include "server/foxglove_channels.hpp"
#include "server/mcap_export.hpp"
#include "server/mcap_writer.hpp"
#include "tests/temp_dir.hpp"
#include "tests/trial_rows.hpp"

namespace softarm {
namespace {

// 1 M samples; the CTest smoke run (tests/bench/CMakeLists.txt) sets SOFTARM_MCAP_BENCH_SAMPLES
// to a few thousand so it only proves the benchmark runs.
std::int64_t sample_count() {
  const char* given = std::getenv("SOFTARM_MCAP_BENCH_SAMPLES");
  const long long n = given != nullptr ? std::atoll(given) : 0;
  return n > 0 ? n : 1'000'000;
}
const std::int64_t kSamples = sample_count();

// One filled database for every benchmark of the run.
struct Trial {
  testing::TempDir dir{"softarm-bench"};
  db::Database database{dir.file("mcap.db")};
  std::int64_t id = bench::stored_trial(database, kSamples);
};
Trial& trial() {
  static Trial t;
  return t;
}

std::int64_t csv_bytes = 0;

// CPU seconds of every thread of the process (reader, encoder, compressor): the work an export
// costs, which a loaded machine's wall time hides. On an idle 2-core machine wall >= cpu / 2.
double process_cpu_s() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return static_cast<double>(u.ru_utime.tv_sec + u.ru_stime.tv_sec) +
         1e-6 * static_cast<double>(u.ru_utime.tv_usec + u.ru_stime.tv_usec);
}

// Counts process CPU over the benchmark's loop.
struct CpuClock {
  double start_s = process_cpu_s();
  void report(benchmark::State& state) const {
    state.counters["cpu_s"] = (process_cpu_s() - start_s) / static_cast<double>(state.iterations());
  }
};

void report(benchmark::State& state, std::int64_t bytes) {
  state.SetItemsProcessed(state.iterations() * kSamples);  // samples/s
  state.counters["MB"] = static_cast<double>(bytes) / 1e6;
  if (csv_bytes > 0) state.counters["vs_csv"] = static_cast<double>(bytes) / static_cast<double>(csv_bytes);
}

void BM_CsvExport(benchmark::State& state) {
  Trial& t = trial();
  bench::NullBuffer sink;
  std::ostream out(&sink);
  const CpuClock cpu;
  for (auto _ : state) {
    sink.bytes = 0;
    t.database.export_csv(t.id, out);
  }
  csv_bytes = sink.bytes;
  cpu.report(state);
  report(state, sink.bytes);
}
BENCHMARK(BM_CsvExport)->Iterations(1)->UseRealTime()->Unit(benchmark::kMillisecond);

// The export as softarm serves it, with the writer's settings as arguments.
void BM_McapExport(benchmark::State& state) {
  Trial& t = trial();
  server::McapExportOptions options;
  options.zstd_level = static_cast<int>(state.range(0));
  options.chunk_bytes = static_cast<std::size_t>(state.range(1)) * 1024;
  options.threaded = state.range(2) != 0;
  options.chunk_crc = state.range(3) != 0;
  options.pose_period_ns = static_cast<std::uint64_t>(state.range(4)) * 1'000'000;
  std::int64_t bytes = 0;
  const CpuClock cpu;
  for (auto _ : state) {
    bytes = 0;
    server::export_trial_mcap(
        t.database, t.id,
        [&](std::string_view b) {
          bytes += static_cast<std::int64_t>(b.size());
          return true;
        },
        options);
  }
  cpu.report(state);
  report(state, bytes);
}
BENCHMARK(BM_McapExport)
    ->ArgNames({"level", "chunk_kib", "thread", "crc", "pose_ms"})
    ->Args({1, 1024, 1, 1, 20})   // the default: tip and target at 50 Hz
    ->Args({1, 1024, 1, 1, 0})    // tip and target every sample
    ->Args({1, 1024, 0, 1, 20})   // no compression thread
    ->Args({1, 1024, 1, 0, 20})   // no chunk CRC
    ->Args({-1, 1024, 1, 1, 20})  // zstd's fast levels
    ->Args({-3, 1024, 1, 1, 20})
    ->Args({3, 1024, 1, 1, 20})
    ->Args({1, 256, 1, 1, 20})  // chunk size
    ->Args({1, 4096, 1, 1, 20})
    ->Iterations(1)
    ->UseRealTime()
    ->Unit(benchmark::kMillisecond);

// Where the time goes: the read alone, and read + JSON encoding without MCAP or zstd.
void BM_ReadOnly(benchmark::State& state) {
  Trial& t = trial();
  double sum = 0.0;
  const CpuClock cpu;
  for (auto _ : state)
    t.database.for_each_sample_block(t.id, [&](std::span<const control::Sample> block) {
      for (const control::Sample& s : block) sum += s.t_s;
      return true;
    });
  benchmark::DoNotOptimize(sum);
  cpu.report(state);
  report(state, 0);
}
BENCHMARK(BM_ReadOnly)->Iterations(1)->UseRealTime()->Unit(benchmark::kMillisecond);

void BM_ReadAndEncode(benchmark::State& state) {
  Trial& t = trial();
  std::string out;
  std::int64_t bytes = 0;
  const CpuClock cpu;
  for (auto _ : state)
    t.database.for_each_sample_block(t.id, [&](std::span<const control::Sample> block) {
      for (const control::Sample& s : block) {
        out.clear();
        server::foxglove::append_state(s, 1, out);
        server::foxglove::append_pose(s.tip_m, server::foxglove::to_ns(s.t_s), out);
        server::foxglove::append_pose(s.target_m, server::foxglove::to_ns(s.t_s), out);
        bytes += static_cast<std::int64_t>(out.size());
      }
      return true;
    });
  cpu.report(state);
  report(state, bytes);
}
BENCHMARK(BM_ReadAndEncode)->Iterations(1)->UseRealTime()->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace softarm

BENCHMARK_MAIN();
