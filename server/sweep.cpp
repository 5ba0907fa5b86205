#include "server/sweep.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <exception>
#include <mutex>
#include <sstream>
#include <thread>

#include "server/plan.hpp"

namespace softarm::server {
namespace {

using control::Vec3;

// |a - b| over the coordinates the preset regulates.
double regulated_distance(const std::array<bool, 3>& regulated, const Vec3& a, const Vec3& b) {
  double sum = 0.0;
  for (int k = 0; k < 3; ++k)
    if (regulated[k]) sum += (a[k] - b[k]) * (a[k] - b[k]);
  return std::sqrt(sum);
}

constexpr double kMinStep_m = 1e-3;

}  // namespace

const char* to_string(SweepFailure failure) noexcept {
  switch (failure) {
    case SweepFailure::kNone: return "";
    case SweepFailure::kNeverWithinBand: return "never_within_1mm";
    case SweepFailure::kUnreachable: return "unreachable";
    case SweepFailure::kFault: return "fault";
  }
  return "fault";
}

int sweep_jobs(int jobs) noexcept {
  if (jobs > 0) return jobs;
  return std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
}

SweepResult run_sweep_case(const SweepSettings& settings, const SweepRun& run, const std::atomic<bool>* cancel) {
  const auto wall_start = std::chrono::steady_clock::now();
  SweepResult out;
  auto finish = [&] {
    out.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - wall_start).count();
    return out;
  };
  try {
    RunSpec spec;
    spec.preset = settings.preset;
    if (run.gains) spec.preset.gains = *run.gains;
    spec.estimator = run.estimator;
    spec.rbfnn = run.rbfnn;
    spec.target_m = run.target_m;
    spec.duration_s = settings.duration_s;
    spec.force = settings.force;
    spec.mapping = settings.mapping;
    if (run.plan) {
      spec.plan = run.plan->schedule;
      spec.plan_paths = run.plan->paths;
      spec.duration_s = static_cast<double>(run.plan->ticks) * settings.preset.control_period_s;
    }
    SimulatedRun sim(spec);
    const std::array<bool, 3> regulated = control::regulated_axes(settings.preset);
    Vec3 target = sim.target();
    const double period_s = sim.period_s();
    const std::int64_t window_ticks = std::max<std::int64_t>(1, std::llround(settings.final_window_s / period_s));
    const std::int64_t window_from = std::max<std::int64_t>(0, sim.ticks() - window_ticks);

    control::Sample s;
    bool first = true;
    Vec3 step_dir = Vec3::Zero();
    double step_m = 0.0;
    double max_beyond_m = 0.0;
    double overshoot_pct = std::numeric_limits<double>::quiet_NaN();  // the largest over the steps
    double step_t0_s = 0.0;
    double last_outside_s = 0.0;
    // A step's overshoot, in % of its length, into overshoot_pct (steps under 1 mm have none).
    auto end_step = [&] {
      if (step_m < kMinStep_m) return;
      const double pct = 100.0 * max_beyond_m / step_m;
      overshoot_pct = std::isnan(overshoot_pct) ? pct : std::max(overshoot_pct, pct);
    };
    double error_m = 0.0;
    double window_sum_m = 0.0;
    std::int64_t window_n = 0;
    double iae = 0.0;
    double effort = 0.0;
    const std::int64_t ticks_per_s = std::max<std::int64_t>(1, std::llround(1.0 / period_s));
    while (!sim.done()) {
      if (cancel != nullptr && s.seq % ticks_per_s == 0 && cancel->load(std::memory_order_relaxed)) {
        out.failure = SweepFailure::kFault;
        out.detail = "cancelled";
        return finish();
      }
      sim.step(s);
      if (run.on_sample) run.on_sample(s);
      const Vec3 tip = s.has_true_tip ? s.true_tip_m : s.tip_m;
      if (!tip.allFinite()) {
        out.failure = SweepFailure::kFault;
        out.detail = "the simulated tip left the finite numbers at t = " + std::to_string(s.t_s) + " s";
        return finish();
      }
      bool new_step = first;
      if (run.plan) {
        // A plan moves the target: a jump starts a new step, a path is followed within one.
        if (!first && regulated_distance(regulated, s.target_m, target) >= kMinStep_m) new_step = true;
        target = s.target_m;
      }
      if (new_step) {
        // The step: from where the arm is to the target, over the regulated coordinates.
        if (!first) end_step();
        Vec3 step = target - tip;
        for (int k = 0; k < 3; ++k)
          if (!regulated[k]) step[k] = 0.0;
        step_m = step.norm();
        step_dir = step_m > 0.0 ? Vec3(step / step_m) : Vec3::Zero();
        max_beyond_m = 0.0;
        step_t0_s = s.t_s;
        last_outside_s = s.t_s;
        first = false;
      }
      error_m = regulated_distance(regulated, tip, target);
      if (error_m > settings.band_m) last_outside_s = s.t_s;
      if (step_m >= kMinStep_m) max_beyond_m = std::max(max_beyond_m, (tip - target).dot(step_dir));
      iae += error_m * period_s;
      double u2 = 0.0;
      for (int j = 0; j < s.fmas; ++j) u2 += s.command[j].u * s.command[j].u;
      effort += u2 * period_s;
      if (s.seq >= window_from) {
        window_sum_m += error_m;
        ++window_n;
      }
    }
    end_step();
    out.step_m = step_m;
    out.overshoot_pct = overshoot_pct;
    out.final_error_m = window_n > 0 ? window_sum_m / static_cast<double>(window_n) : error_m;
    out.iae_m_s = iae;
    out.effort_u2_s = effort;
    out.reached = error_m <= settings.band_m;
    if (out.reached)
      out.settle_s = last_outside_s - step_t0_s;
    else
      out.failure = SweepFailure::kNeverWithinBand;
  } catch (const UnreachableTarget& e) {
    out.failure = SweepFailure::kUnreachable;
    out.detail = e.what();
  } catch (const std::exception& e) {
    out.failure = SweepFailure::kFault;
    out.detail = e.what();
  }
  return finish();
}

std::vector<SweepResult> run_sweep(const SweepSettings& settings, const std::vector<SweepRun>& runs, int jobs,
                                   const SweepProgress& progress, const std::atomic<bool>* cancel) {
  std::vector<SweepResult> results(runs.size());
  std::atomic<std::size_t> next{0};
  std::size_t done = 0;
  std::mutex progress_mutex;
  auto worker = [&] {
    for (;;) {
      if (cancel != nullptr && cancel->load(std::memory_order_relaxed)) return;
      const std::size_t i = next.fetch_add(1, std::memory_order_relaxed);
      if (i >= runs.size()) return;
      results[i] = run_sweep_case(settings, runs[i], cancel);
      std::lock_guard lock(progress_mutex);
      ++done;
      if (progress) progress(done, runs.size());
    }
  };
  const int threads =
      static_cast<int>(std::min(static_cast<std::size_t>(sweep_jobs(jobs)), std::max<std::size_t>(1, runs.size())));
  std::vector<std::thread> pool;
  pool.reserve(static_cast<std::size_t>(threads - 1));
  for (int t = 1; t < threads; ++t) pool.emplace_back(worker);
  worker();  // the calling thread is one of the workers
  for (std::thread& t : pool) t.join();
  if (cancel != nullptr && cancel->load()) {
    for (std::size_t i = 0; i < runs.size(); ++i) {
      if (results[i].failure == SweepFailure::kNone && std::isnan(results[i].final_error_m)) {
        results[i].failure = SweepFailure::kFault;
        results[i].detail = "cancelled";
      }
    }
  }
  return results;
}

SweepProgressBar::SweepProgressBar(std::ostream& out, bool terminal, std::string label, std::string unit)
    : out_(out),
      terminal_(terminal),
      label_(std::move(label)),
      unit_(std::move(unit)),
      start_(std::chrono::steady_clock::now()),
      last_line_(start_) {}

void SweepProgressBar::update(std::size_t done, std::size_t total) {
  const auto now = std::chrono::steady_clock::now();
  const bool last = done >= total;
  const std::size_t step = total > 0 ? done * 20 / total : 20;  // 5 % steps
  if (!terminal_ && !last && step == last_step_ && now - last_line_ < std::chrono::seconds(10)) return;
  last_step_ = step;
  last_line_ = now;
  const double elapsed_s = std::chrono::duration<double>(now - start_).count();
  const double rate = elapsed_s > 0.0 ? static_cast<double>(done) / elapsed_s : 0.0;
  std::ostringstream line;
  line.setf(std::ios::fixed);
  line.precision(1);
  line << label_ << ": ";
  if (terminal_) {
    constexpr int kWidth = 30;
    const int filled = total > 0 ? static_cast<int>(kWidth * done / total) : kWidth;
    line << '[' << std::string(static_cast<std::size_t>(filled), '#')
         << std::string(static_cast<std::size_t>(kWidth - filled), '.') << "] ";
  }
  line << done << "/" << total << ' ' << unit_ << ", " << rate << ' ' << unit_ << "/s, ";
  if (last)
    line << "done in " << elapsed_s << " s";
  else if (rate > 0.0)
    line << "ETA " << static_cast<double>(total - done) / rate << " s";
  else
    line << "ETA -";
  if (terminal_)
    out_ << '\r' << line.str() << "   " << (last ? "\n" : "") << std::flush;
  else
    out_ << line.str() << '\n' << std::flush;
}

}  // namespace softarm::server
