// softarm export: one stored trial to MCAP / CSV / JSON files, the bytes of the REST downloads.
#pragma once

#include <cstdio>
#include <functional>
#include <string>
#include <string_view>

#include "server/cli.hpp"

namespace softarm::server {

// Exit status 0; throws CliError for a missing database file, an unknown trial or an output that
// cannot be opened, std::runtime_error for a failed write (a partial output is removed).
int run_export(const ExportOptions& options);

// A sink that writes to an open file (the MCAP writer's and the CSV/JSON streams' target), for
// `export` and `simulate --mcap`. Not thread-safe; false once a write failed.
class FileSink {
 public:
  explicit FileSink(std::string path);  // throws CliError if it cannot be created
  FileSink(const FileSink&) = delete;
  FileSink& operator=(const FileSink&) = delete;
  ~FileSink();
  bool write(std::string_view bytes) noexcept;
  // Flushes and closes; throws std::runtime_error naming the file if any write failed.
  void close();
  // Closes and removes the file unless close() succeeded (an export that did not finish).
  void discard() noexcept;
  std::function<bool(std::string_view)> sink() {
    return [this](std::string_view bytes) { return write(bytes); };
  }

 private:
  std::string path_;
  std::FILE* file_ = nullptr;
  bool ok_ = true;
  bool complete_ = false;  // closed with every byte written
};

}  // namespace softarm::server
