#include "server/tune_job.hpp"

#include <pthread.h>
#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <exception>
#include <utility>

namespace softarm::server {
namespace {

Json progress_json(const TuneProgress& p) {
  return Json{{"round", p.round},
              {"rounds", p.rounds},
              {"runs_done", p.runs_done},
              {"runs_total", p.runs_total},
              {"best_cost", number_or_null(p.best_cost)},
              {"elapsed_s", p.elapsed_s}};
}

}  // namespace

TuneJob::TuneJob(std::function<void(const Json&)> emit, int nice_increment)
    : emit_(std::move(emit)), nice_increment_(nice_increment) {}

TuneJob::~TuneJob() { stop(); }

ApiResult TuneJob::start(TuneSettings settings) {
  Json status;
  {
    std::lock_guard lock(mutex_);
    if (stopped_) return api_error(503, "stopping", "the server is stopping");
    if (state_ == "running")
      return api_error(409, "tune_running", "a tune is running; cancel it with DELETE /api/tune or wait for it",
                       Json{{"id", id_}});
    if (thread_.joinable()) thread_.join();  // the last one has ended: its thread returns at once
    cancel_ = false;
    state_ = "running";
    ++id_;
    progress_ = TuneProgress{};
    progress_.runs_total = static_cast<std::size_t>(settings.budget_runs);
    result_ = nullptr;
    error_.clear();
    thread_ = std::thread([this, s = std::move(settings), id = id_] { run(s, id); });
    status = status_locked();
  }
  if (emit_) emit_(Json{{"type", "event"}, {"event", "tune"}, {"status", "running"}, {"id", status["id"]}});
  return ApiResult{202, status};
}

Json TuneJob::status() const {
  std::lock_guard lock(mutex_);
  return status_locked();
}

Json TuneJob::status_locked() const {
  Json j{{"status", state_}, {"id", id_}, {"progress", progress_json(progress_)}, {"result", result_}};
  if (!error_.empty()) j["error"] = error_;
  return j;
}

ApiResult TuneJob::cancel() {
  std::lock_guard lock(mutex_);
  if (state_ != "running") return api_error(409, "no_tune", "no tune is running", Json{{"status", state_}});
  cancel_ = true;
  Json j = status_locked();
  j["status"] = "cancelling";
  return ApiResult{202, j};
}

void TuneJob::stop() {
  std::thread thread;
  {
    std::lock_guard lock(mutex_);
    stopped_ = true;
    cancel_ = true;
    thread = std::move(thread_);
  }
  if (thread.joinable()) thread.join();
}

void TuneJob::run(const TuneSettings& settings, std::uint64_t id) {
  pthread_setname_np(pthread_self(), "softarm-tune");
  if (nice_increment_ != 0) {
    // Linux keeps a nice value per thread, and threads inherit it: this lowers the tune and the
    // sweep workers it starts, not the loop.
    const auto tid = static_cast<id_t>(gettid());
    errno = 0;
    const int now = getpriority(PRIO_PROCESS, tid);
    if (errno == 0) (void)setpriority(PRIO_PROCESS, tid, std::min(19, now + nice_increment_));
  }
  auto last_event = std::chrono::steady_clock::now();
  const auto on_progress = [&](const TuneProgress& p) {
    {
      std::lock_guard lock(mutex_);
      progress_ = p;
    }
    const auto now = std::chrono::steady_clock::now();
    if (!emit_ || now - last_event < std::chrono::milliseconds(250)) return;
    last_event = now;
    emit_(
        Json{{"type", "event"}, {"event", "tune"}, {"status", "running"}, {"id", id}, {"progress", progress_json(p)}});
  };
  std::string state = "done";
  Json result = nullptr;
  std::string error;
  try {
    const TuneResult r = run_tune(settings, on_progress, &cancel_);
    result = tune_result_to_json(settings, r);
    if (r.cancelled) state = "cancelled";
  } catch (const std::exception& e) {
    state = "failed";
    error = e.what();
  }
  Json event{{"type", "event"}, {"event", "tune"}, {"status", state}, {"id", id}};
  {
    std::lock_guard lock(mutex_);
    state_ = state;
    result_ = std::move(result);
    error_ = error;
    event["progress"] = progress_json(progress_);
    if (state == "done") event["gains"] = result_["gains"];
  }
  if (!error.empty()) event["error"] = error;
  if (emit_) emit_(event);
}

}  // namespace softarm::server
