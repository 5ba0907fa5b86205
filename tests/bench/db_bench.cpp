// The trial log's budgets (SPEC §9): bulk insert >= 300k samples/s, CSV export from the
// database >= 500k rows/s, sustained 1 kHz logging through the writer with zero drops. Every
// figure is on a real file in a temporary folder (WAL, synchronous=NORMAL).
#include <benchmark/benchmark.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <ostream>
#include <streambuf>
#include <string>
#include <thread>
#include <vector>

#include "db/database.hpp"
#include "db/writer.hpp"
#include "server/plot.hpp"
#include "tests/temp_dir.hpp"
#include "tests/trial_rows.hpp"

namespace softarm {
namespace {

using bench::info;
using bench::make_sample;
using bench::NullBuffer;
using bench::stored_trial;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

struct TempDir : testing::TempDir {
  TempDir() : testing::TempDir("softarm-bench") {}
};

server::FigureInfo plot_info() {
  server::FigureInfo info;
  info.name = "bench";
  info.preset = "fma-2";
  info.estimator = "integral";
  return info;
}

void BM_BulkInsert(benchmark::State& state) {
  TempDir dir;
  db::Database database(dir.file("bulk.db"));
  const std::int64_t trial = database.create_trial(info());
  const auto batch = static_cast<std::size_t>(state.range(0));
  std::vector<control::Sample> samples;
  for (std::size_t i = 0; i < batch; ++i) samples.push_back(make_sample(static_cast<std::int64_t>(i)));
  std::int64_t seq = 0;
  for (auto _ : state) {
    for (control::Sample& s : samples) s.seq = seq++;
    database.insert_samples(trial, samples);  // one transaction per batch
  }
  state.SetItemsProcessed(seq);  // samples/s
  state.counters["samples_per_s"] = benchmark::Counter(static_cast<double>(seq), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_BulkInsert)->Arg(100)->Arg(1000)->Arg(10000)->UseRealTime()->Unit(benchmark::kMillisecond);

void BM_CsvExportFromDb(benchmark::State& state) {
  TempDir dir;
  db::Database database(dir.file("export.db"));
  const auto rows = state.range(0);
  const std::int64_t trial = stored_trial(database, rows);
  NullBuffer sink;
  std::ostream out(&sink);
  for (auto _ : state) database.export_csv(trial, out);
  state.SetItemsProcessed(state.iterations() * rows);  // rows/s
  state.counters["bytes_per_row"] = static_cast<double>(sink.bytes) / static_cast<double>(state.iterations() * rows);
}
BENCHMARK(BM_CsvExportFromDb)->Arg(100000)->UseRealTime()->Unit(benchmark::kMillisecond);

void BM_JsonExportFromDb(benchmark::State& state) {
  TempDir dir;
  db::Database database(dir.file("export.db"));
  const auto rows = state.range(0);
  const std::int64_t trial = stored_trial(database, rows);
  NullBuffer sink;
  std::ostream out(&sink);
  for (auto _ : state) database.export_json(trial, out);
  state.SetItemsProcessed(state.iterations() * rows);
}
BENCHMARK(BM_JsonExportFromDb)->Arg(100000)->UseRealTime()->Unit(benchmark::kMillisecond);

// Reading a trial back sample by sample (what the plot code does), without formatting.
void BM_ForEachSample(benchmark::State& state) {
  TempDir dir;
  db::Database database(dir.file("read.db"));
  const auto rows = state.range(0);
  const std::int64_t trial = stored_trial(database, rows);
  double sum = 0.0;
  for (auto _ : state) database.for_each_sample(trial, [&](const control::Sample& s) { sum += s.tip_m.x(); });
  benchmark::DoNotOptimize(sum);
  state.SetItemsProcessed(state.iterations() * rows);
}
BENCHMARK(BM_ForEachSample)->Arg(100000)->UseRealTime()->Unit(benchmark::kMillisecond);

// GET /api/trials/{id}/plot.png end to end for a 1M-sample trial: the time range from the two
// ends of the trial, one pass through the accumulator, render and encode (SPEC §9: <= 200 ms for
// the figure; the DB read dominates, see read_ms).
void BM_PlotPngFromDb(benchmark::State& state) {
  TempDir dir;
  db::Database database(dir.file("plot.db"));
  const auto rows = state.range(0);
  const std::int64_t trial = stored_trial(database, rows);
  server::PlotOptions options;
  double read_s = 0.0, render_s = 0.0;
  for (auto _ : state) {
    const auto start = Clock::now();
    const auto range = database.time_range(trial);
    server::PlotAccumulator acc(range->first, range->second, options.width_px, options.signals);
    database.for_each_sample(trial, [&](const control::Sample& s) { acc.add(s); });
    const auto read = Clock::now();
    const server::PlotFigure figure = server::render_plot(acc, plot_info(), options);
    benchmark::DoNotOptimize(figure.png.data());
    read_s += std::chrono::duration<double>(read - start).count();
    render_s += std::chrono::duration<double>(Clock::now() - read).count();
  }
  state.counters["read_ms"] = benchmark::Counter(read_s * 1e3, benchmark::Counter::kAvgIterations);
  state.counters["render_encode_ms"] = benchmark::Counter(render_s * 1e3, benchmark::Counter::kAvgIterations);
  state.SetItemsProcessed(state.iterations() * rows);
}
BENCHMARK(BM_PlotPngFromDb)->Arg(1000000)->Iterations(2)->UseRealTime()->Unit(benchmark::kMillisecond);

// The same figure for a finished long trial, from the decimated copy kept with it (what
// plot.png does for a trial of >= 100k samples): read the blob, restore, render.
void BM_PlotPngFromSummary(benchmark::State& state) {
  TempDir dir;
  db::Database database(dir.file("summary.db"));
  const std::int64_t trial = database.create_trial(info());
  const auto rows = state.range(0);
  server::PlotAccumulator made(0.0, 0.001 * static_cast<double>(rows - 1), 2000);
  for (std::int64_t seq = 0; seq < rows; ++seq) made.add(make_sample(seq));
  database.put_trial_blob(trial, "plot_summary", made.to_bytes());
  double read_s = 0.0, render_s = 0.0;
  std::size_t blob_bytes = 0;
  for (auto _ : state) {
    const auto start = Clock::now();
    const auto bytes = database.trial_blob(trial, "plot_summary");
    const std::optional<server::PlotAccumulator> acc = server::PlotAccumulator::from_bytes(*bytes);
    const auto read = Clock::now();
    const server::PlotFigure figure = server::render_plot(*acc, plot_info(), server::PlotOptions{});
    benchmark::DoNotOptimize(figure.png.data());
    read_s += std::chrono::duration<double>(read - start).count();
    render_s += std::chrono::duration<double>(Clock::now() - read).count();
    blob_bytes = bytes->size();
  }
  state.counters["read_ms"] = benchmark::Counter(read_s * 1e3, benchmark::Counter::kAvgIterations);
  state.counters["render_encode_ms"] = benchmark::Counter(render_s * 1e3, benchmark::Counter::kAvgIterations);
  state.counters["summary_kB"] = static_cast<double>(blob_bytes) / 1024.0;
}
BENCHMARK(BM_PlotPngFromSummary)->Arg(1000000)->UseRealTime()->Unit(benchmark::kMillisecond);

// A fake control loop at 1 kHz (absolute deadlines) for ~2 s through the writer: dropped must
// be 0; reports the writer's worst batch latency and the longest a sample waited for its batch.
void BM_SustainedLogging(benchmark::State& state) {
  TempDir dir;
  const fs::path path = dir.file("sustained.db");
  db::Database database(path);
  constexpr std::int64_t kTicks = 2000;
  db::TrialWriterStats stats;
  double max_push_s = 0.0;
  double total_push_s = 0.0;
  for (auto _ : state) {
    const std::int64_t trial = database.create_trial(info());
    db::TrialWriter writer(path);
    writer.begin_trial(trial);
    auto deadline = Clock::now();
    for (std::int64_t seq = 0; seq < kTicks; ++seq) {
      deadline += std::chrono::milliseconds(1);
      std::this_thread::sleep_until(deadline);
      const control::Sample sample = make_sample(seq);
      const auto before = Clock::now();
      writer.push(sample);
      const double push_s = std::chrono::duration<double>(Clock::now() - before).count();
      max_push_s = std::max(max_push_s, push_s);
      total_push_s += push_s;
    }
    const db::TrialEnd end = writer.end_trial();
    writer.flush();
    stats = writer.stats();
    if (end.dropped != 0 || stats.dropped != 0 || database.sample_count(trial) != kTicks) {
      state.SkipWithError("samples were dropped at 1 kHz");
    }
  }
  state.counters["dropped"] = static_cast<double>(stats.dropped);
  state.counters["written"] = static_cast<double>(stats.written);
  state.counters["commits"] = static_cast<double>(stats.commits);
  state.counters["max_batch_latency_ms"] = 1e3 * stats.max_batch_latency_s;
  state.counters["max_commit_delay_ms"] = 1e3 * stats.max_commit_delay_s;
  // push() itself (a 304-byte copy and two atomics); the maximum includes preemption of this thread.
  state.counters["mean_push_ns"] = 1e9 * total_push_s / static_cast<double>(kTicks);
  state.counters["max_push_us"] = 1e6 * max_push_s;
}
BENCHMARK(BM_SustainedLogging)->Iterations(1)->UseRealTime()->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace softarm

BENCHMARK_MAIN();
