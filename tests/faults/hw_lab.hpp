// What the hardware fault tests against a real `softarm serve` share: the lab's devices emulated
// in this process (hardware/emulated_lab.hpp, so a test can break them while the server runs),
// the lab.json that points a real `softarm serve --plant hardware` process at them, and that
// server's state over HTTP.
#pragma once

#include <gtest/gtest.h>

#include <chrono>
#include <cstdint>
#include <fstream>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <regex>
#include <string>
#include <thread>

#include "hardware/emulated_lab.hpp"
#include "server/lab_config.hpp"
#include "tests/server/serve_support.hpp"
#include "tests/temp_dir.hpp"

namespace softarm::testing {

class ServedLab {
 public:
  using Json = nlohmann::json;
  using Clock = std::chrono::steady_clock;

  explicit ServedLab(const std::string& preset, hardware::TrackerKind tracker = hardware::TrackerKind::kNdi)
      : preset_(preset), lab_(hardware::EmulatedLabOptions{.preset = preset, .tracker = tracker}) {
    lab_.start();
  }
  ~ServedLab() {
    server_.reset();  // SIGKILL if still running: before the devices go away
    lab_.stop();
  }

  // Writes lab.json (the emulated lab's, changed by `adjust`), starts `softarm serve --plant
  // hardware` on it (a server started before is killed first) and waits for its URL. false if
  // it printed none within 10 s.
  bool serve(const std::function<void(Json&)>& adjust = {}) {
    server_.reset();
    Json config = server::lab_config_json(lab_.lab_config());
    if (adjust) adjust(config);
    const auto path = dir_.path() / "lab.json";
    std::ofstream(path) << config.dump(2);
    ++servers_;
    const std::string log = "serve-" + std::to_string(servers_) + ".log";
    server_ = std::make_unique<ServeProcess>(
        dir_.path() / "trials.db", dir_.path() / log,
        std::vector<std::string>{"--plant", "hardware", "--preset", preset_, "--config", path.string()});
    return server_->port > 0;
  }
  ServeProcess& server() { return *server_; }
  hardware::EmulatedLab& lab() { return lab_; }
  hardware::NdiEmulator& ndi() { return *lab_.ndi(); }

  HttpResponse get(const std::string& path) { return http(server_->port, "GET", path); }
  HttpResponse post(const std::string& path, const std::string& body = "") {
    return http(server_->port, "POST", path, body);
  }
  Json state() {
    const HttpResponse r = get("/api/state");
    return r.status == 200 ? Json::parse(r.body, nullptr, false) : Json();
  }
  // A counter of /metrics, e.g. ("timeouts", "pressure"); -1 if not there.
  std::int64_t device_counter(const std::string& counter, const std::string& device) {
    const std::string text = get("/metrics").body;
    const std::regex line("softarm_device_" + counter + "_total\\{device=\"" + device + "\"\\} (\\d+)");
    std::smatch m;
    return std::regex_search(text, m, line) ? std::stoll(m[1]) : -1;
  }

  // Polls GET /api/state every 10 ms until `holds(state)`; the seconds it took, or nullopt (and
  // the last state in last_state()) after `timeout`.
  template <typename Holds>
  std::optional<double> wait_state(Holds holds, std::chrono::milliseconds timeout) {
    const auto start = Clock::now();
    while (Clock::now() - start < timeout) {
      last_state_ = state();
      if (last_state_.is_object() && holds(last_state_))
        return std::chrono::duration<double>(Clock::now() - start).count();
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    return std::nullopt;
  }
  const Json& last_state() const { return last_state_; }

  // The tracker's frames are fresh (a complete frame under 100 ms old).
  static bool frames_fresh(const Json& s) {
    return s["tracker_frame_age_s"].is_number() && s["tracker_frame_age_s"].get<double>() < 0.1;
  }
  static bool idle_and_ok(const Json& s) { return s["mode"] == "idle" && s["safety"] == "ok" && s["fault"].is_null(); }
  static double pressure_sum_kpa(const Json& s) {
    double sum = 0.0;
    for (const Json& segment : s["segments"])
      for (const Json& p : segment["pressure_kpa"]) sum += p.get<double>();
    return sum;
  }

 private:
  TempDir dir_{"softarm-hw-fault"};
  std::string preset_;
  hardware::EmulatedLab lab_;
  std::unique_ptr<ServeProcess> server_;
  int servers_ = 0;
  Json last_state_;
};

}  // namespace softarm::testing
