#include "server/export_command.hpp"

#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <iostream>
#include <memory>
#include <optional>
#include <ostream>
#include <streambuf>
#include <vector>

#include "db/database.hpp"
#include "server/mcap_export.hpp"
#include "server/sweep.hpp"
#include "server/trial_figure.hpp"

namespace softarm::server {

FileSink::FileSink(std::string path) : path_(std::move(path)) {
  file_ = std::fopen(path_.c_str(), "wb");
  if (file_ == nullptr) throw CliError("cannot write '" + path_ + "': " + std::strerror(errno));
}

FileSink::~FileSink() {
  if (file_ != nullptr) std::fclose(file_);
}

bool FileSink::write(std::string_view bytes) noexcept {
  if (ok_ && !bytes.empty()) ok_ = std::fwrite(bytes.data(), 1, bytes.size(), file_) == bytes.size();
  return ok_;
}

void FileSink::close() {
  if (file_ == nullptr) return;
  const bool flushed = std::fflush(file_) == 0;
  const int error = errno;
  const bool closed = std::fclose(file_) == 0;
  file_ = nullptr;
  if (!ok_ || !flushed || !closed)
    throw std::runtime_error("error writing '" + path_ + "': " + std::strerror(ok_ && flushed ? errno : error));
  complete_ = true;
}

void FileSink::discard() noexcept {
  if (file_ != nullptr) std::fclose(file_);
  file_ = nullptr;
  if (complete_) return;
  // Only a file this export made: never a device or a pipe it was pointed at.
  std::error_code ec;
  if (std::filesystem::is_regular_file(path_, ec)) std::filesystem::remove(path_, ec);
}

namespace {

// The CSV / JSON exports write to a std::ostream.
class SinkBuf final : public std::streambuf {
 public:
  explicit SinkBuf(FileSink& sink) : sink_(sink) {}

 protected:
  std::streamsize xsputn(const char* s, std::streamsize n) override {
    return sink_.write({s, static_cast<std::size_t>(n)}) ? n : 0;
  }
  int_type overflow(int_type c) override {
    if (traits_type::eq_int_type(c, traits_type::eof())) return traits_type::not_eof(c);
    const char ch = traits_type::to_char_type(c);
    return sink_.write({&ch, 1}) ? c : traits_type::eof();
  }

 private:
  FileSink& sink_;
};

// Progress on stderr once an export has run for a second (a short one prints nothing).
class Progress {
 public:
  Progress(bool quiet, std::string label, std::int64_t total)
      : quiet_(quiet), label_(std::move(label)), total_(total), start_(std::chrono::steady_clock::now()) {}
  void update(std::int64_t done) {
    if (quiet_) return;
    if (!bar_) {
      if (std::chrono::steady_clock::now() - start_ < std::chrono::seconds(1)) return;
      bar_.emplace(std::cerr, isatty(STDERR_FILENO) == 1, label_, "samples");
    }
    bar_->update(static_cast<std::size_t>(done), static_cast<std::size_t>(std::max(done, total_)));
  }
  void done(std::int64_t done) {
    if (bar_) bar_->update(static_cast<std::size_t>(done), static_cast<std::size_t>(done));
  }

 private:
  bool quiet_;
  std::string label_;
  std::int64_t total_;
  std::chrono::steady_clock::time_point start_;
  std::optional<SweepProgressBar> bar_;
};

}  // namespace

int run_export(const ExportOptions& options) {
  db::Database reader = open_stored_database(options.db);
  const std::optional<db::TrialRecord> trial = reader.get_trial(options.trial);
  if (!trial) throw CliError("no trial " + std::to_string(options.trial) + " in '" + options.db + "'");
  const std::int64_t total = trial->stored_samples ? *trial->stored_samples : reader.sample_count(options.trial);

  // Every output is opened before any is written: a bad path fails at once.
  struct Output {
    const std::string* path;
    std::string_view format;
    std::unique_ptr<FileSink> sink;
  };
  std::vector<Output> outputs;
  try {
    for (const auto& [path, format] :
         {std::pair{&options.mcap, "mcap"}, {&options.csv, "csv"}, {&options.json, "json"}})
      if (!path->empty()) outputs.push_back({path, format, std::make_unique<FileSink>(*path)});
    for (Output& out : outputs) {
      Progress progress(options.quiet, "export trial " + std::to_string(options.trial) + " " + std::string(out.format),
                        total);
      if (out.format == "mcap") {
        McapExportOptions mcap;
        mcap.progress = [&](std::int64_t done) { progress.update(done); };
        export_trial_mcap(reader, options.trial, out.sink->sink(), mcap);
      } else {
        SinkBuf buffer(*out.sink);
        std::ostream stream(&buffer);
        if (out.format == "csv")
          reader.export_csv(options.trial, stream);
        else
          reader.export_json(options.trial, stream);
      }
      out.sink->close();
      progress.done(total);
    }
  } catch (...) {
    for (Output& out : outputs) out.sink->discard();
    throw;
  }
  return 0;
}

}  // namespace softarm::server
