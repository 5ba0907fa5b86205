// What the fault tests share: a real `softarm serve` (tests/server/serve_support.hpp) asked over
// HTTP with JSON answers, waits for a condition with a deadline, and the faults themselves: a
// small tmpfs to fill (root only), an immutable file (chattr +i, root only).
#pragma once

#include <sys/mount.h>
#include <sys/statvfs.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "tests/server/serve_support.hpp"

namespace softarm::testing {

using Json = nlohmann::json;

// The answer's JSON body (null if it is not JSON), with the status.
struct JsonResponse {
  int status = 0;
  Json body;
};

inline JsonResponse http_json(int port, const std::string& method, const std::string& path,
                              const std::string& body = "") {
  const HttpResponse r = http(port, method, path, body);
  return {r.status, Json::parse(r.body, nullptr, false)};
}

// Polls `done` every 20 ms until it holds or `timeout` passes; true if it held.
inline bool wait_until(const std::function<bool()>& done, std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (!done()) {
    if (std::chrono::steady_clock::now() > deadline) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return true;
}

// Waits for the process to exit by itself, for at most `timeout`; its wait status, or -1 if it was
// still running (it is then killed).
inline int wait_exit(ChildProcess& process, std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  int status = -1;
  while (process.pid > 0) {
    if (::waitpid(process.pid, &status, WNOHANG) == process.pid) {
      process.pid = -1;
      return status;
    }
    if (std::chrono::steady_clock::now() > deadline) {
      process.kill_hard();
      return -1;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return status;
}

// GET /api/trials/{id} (null body if it fails).
inline Json trial_of(int port, std::int64_t id) {
  const JsonResponse r = http_json(port, "GET", "/api/trials/" + std::to_string(id));
  return r.status == 200 ? r.body : Json();
}

inline std::int64_t stored_samples(int port, std::int64_t id) {
  const Json trial = trial_of(port, id);
  return trial.is_object() ? trial["samples"].get<std::int64_t>() : -1;
}

// A tmpfs of `megabytes` at `path` (created), unmounted when destroyed. mounted() is false
// without root.
class Tmpfs {
 public:
  Tmpfs(const std::filesystem::path& path, int megabytes) : path_(path) {
    std::filesystem::create_directories(path_);
    const std::string options = "size=" + std::to_string(megabytes) + "m";
    mounted_ = ::geteuid() == 0 && ::mount("tmpfs", path_.c_str(), "tmpfs", 0, options.c_str()) == 0;
  }
  ~Tmpfs() {
    if (mounted_) ::umount2(path_.c_str(), MNT_DETACH);
  }
  Tmpfs(const Tmpfs&) = delete;
  Tmpfs& operator=(const Tmpfs&) = delete;
  bool mounted() const noexcept { return mounted_; }

 private:
  std::filesystem::path path_;
  bool mounted_ = false;
};

inline std::uint64_t free_bytes(const std::filesystem::path& dir) {
  struct statvfs fs {};
  if (::statvfs(dir.c_str(), &fs) != 0) return 0;
  return static_cast<std::uint64_t>(fs.f_bavail) * fs.f_frsize;
}

// Writes zeros into `file` until the file system has at most `leave` bytes free (0: until it is
// full); returns the bytes written.
inline std::uint64_t fill_disk(const std::filesystem::path& file, std::uint64_t leave) {
  std::ofstream out(file, std::ios::binary | std::ios::app);
  const std::vector<char> block(64 * 1024, 0);
  std::uint64_t written = 0;
  for (;;) {
    const std::uint64_t free = free_bytes(file.parent_path());
    if (free <= leave) break;
    const std::uint64_t n = leave == 0 ? block.size() : std::min<std::uint64_t>(block.size(), free - leave);
    out.write(block.data(), static_cast<std::streamsize>(n));
    out.flush();
    if (!out) break;  // full
    written += n;
  }
  return written;
}

// chattr +i on `files` (undone when destroyed); applied() is false where chattr is refused.
class Immutable {
 public:
  explicit Immutable(std::vector<std::filesystem::path> files) : files_(std::move(files)) {
    applied_ = ::geteuid() == 0;
    for (const auto& f : files_)
      if (applied_) applied_ = std::system(("chattr +i '" + f.string() + "' 2>/dev/null").c_str()) == 0;
  }
  ~Immutable() { lift(); }
  void lift() {
    for (const auto& f : files_) (void)!std::system(("chattr -i '" + f.string() + "' 2>/dev/null").c_str());
    files_.clear();
  }
  bool applied() const noexcept { return applied_; }

 private:
  std::vector<std::filesystem::path> files_;
  bool applied_ = false;
};

// Starts a trial (no target: the rest pose) and returns its id, or -1.
inline std::int64_t start_trial(int port, const std::string& body = R"({"name":"fault","estimator":"integral"})") {
  const JsonResponse r = http_json(port, "POST", "/api/trials", body);
  return r.status == 201 ? r.body["id"].get<std::int64_t>() : -1;
}

// Starts a trial and waits until more than `samples` of it are stored; its id, or -1.
inline std::int64_t start_logged_trial(int port, std::int64_t samples,
                                       std::chrono::milliseconds timeout = std::chrono::seconds(20)) {
  const std::int64_t id = start_trial(port);
  if (id < 0 || !wait_until([&] { return stored_samples(port, id) > samples; }, timeout)) return -1;
  return id;
}

}  // namespace softarm::testing
