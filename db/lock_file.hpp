// One server per trial log: an exclusive lock on `<database>.lock`, next to the database, held
// for as long as a DatabaseLock lives. It is a flock(2) lock, so the kernel drops it whenever the
// process ends, SIGKILL included, and a lock file left behind never blocks the next server. The
// file holds the holder's PID for the message a second server prints. Headless runs
// (`softarm simulate --db`) take no lock: they only add finished trials, which WAL allows beside
// a running server.
#pragma once

#include <sys/types.h>

#include <filesystem>
#include <stdexcept>
#include <string>

namespace softarm::db {

// Another process holds the lock.
class DatabaseInUse : public std::runtime_error {
 public:
  DatabaseInUse(const std::string& what, pid_t holder) : std::runtime_error(what), holder_(holder) {}
  pid_t holder() const noexcept { return holder_; }  // 0 if its PID could not be read

 private:
  pid_t holder_;
};

class DatabaseLock {
 public:
  // Takes the lock without waiting. Throws DatabaseInUse if another process holds it. If the
  // lock file cannot be created at all (a read-only folder), holds nothing and says why in
  // problem(): such a database cannot be written by a second server either.
  explicit DatabaseLock(const std::filesystem::path& database_path);
  DatabaseLock(const DatabaseLock&) = delete;
  DatabaseLock& operator=(const DatabaseLock&) = delete;
  ~DatabaseLock();

  bool held() const noexcept { return fd_ >= 0; }
  const std::string& problem() const noexcept { return problem_; }
  const std::filesystem::path& path() const noexcept { return path_; }

 private:
  std::filesystem::path path_;
  int fd_ = -1;
  std::string problem_;
};

}  // namespace softarm::db
