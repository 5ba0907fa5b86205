// The server's background tune (POST /api/tune, README "Tune"): one run_tune at a time on its own
// thread at the lowest CPU priority, on a simulated copy of the server's preset: it never sends
// anything to the control loop, its plant or the hardware. Progress and the result are read by
// GET /api/tune and streamed as "tune" events; DELETE /api/tune and the server's stop cancel it.
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <mutex>
#include <string>
#include <thread>

#include "server/api.hpp"
#include "server/tune.hpp"

namespace softarm::server {

class TuneJob {
 public:
  // emit: the server's event sink ({"type":"event","event":"tune",...}); nice_increment: added to
  // the tune thread's nice value (its sweep workers inherit it), so the loop keeps its timing.
  explicit TuneJob(std::function<void(const Json&)> emit, int nice_increment = 19);
  ~TuneJob();
  TuneJob(const TuneJob&) = delete;
  TuneJob& operator=(const TuneJob&) = delete;

  // 202 with the status, or 409 tune_running while one runs (503 once stopped).
  ApiResult start(TuneSettings settings);
  // {"status":"idle"|"running"|"done"|"cancelled"|"failed","id":N,"progress":{"round","rounds",
  //  "runs_done","runs_total","best_cost","elapsed_s"},"result":tune_result_to_json|null,"error"?}
  Json status() const;
  // 202 {"status":"cancelling",...} while one runs; 409 no_tune otherwise.
  ApiResult cancel();
  // Cancels and joins; idempotent. What the server's shutdown calls first.
  void stop();

 private:
  void run(const TuneSettings& settings, std::uint64_t id);
  Json status_locked() const;

  const std::function<void(const Json&)> emit_;
  const int nice_increment_;
  mutable std::mutex mutex_;
  std::thread thread_;
  std::atomic<bool> cancel_{false};
  bool stopped_ = false;
  std::string state_ = "idle";
  std::uint64_t id_ = 0;
  TuneProgress progress_;
  Json result_;
  std::string error_;
};

}  // namespace softarm::server
