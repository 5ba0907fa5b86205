// A run's samples and events as an MCAP file on the Foxglove channels (server/foxglove_channels.hpp),
// the content README "Foxglove and MCAP" describes: /softarm/state once per sample; /softarm/tip
// and /softarm/target at 50 Hz, the live rate (the first sample of each 20 ms of plant time; the
// state carries both at every sample); on /softarm/scene the workspace once (at the first sample)
// and the arm at 50 Hz; each event on /softarm/events. Log and publish time: the sample's (or
// event's) plant time t_s in ns.
//
// Used by GET /api/trials/{id}/trial.mcap and `softarm export --mcap` (export_trial_mcap, from
// the database) and by `softarm simulate --mcap` (McapTrialWriter, as samples are produced).
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <string_view>

#include "control/params.hpp"
#include "control/types.hpp"
#include "server/mcap_writer.hpp"

namespace softarm::db {
class Database;
}

namespace softarm::server {

// The live stream's rate, 50 Hz: the arm scene, and tip and target by default.
inline constexpr std::uint64_t kMcapViewPeriod_ns = 20'000'000;

struct McapExportOptions {
  int zstd_level = 1;                  // README "MCAP export" says why
  std::size_t chunk_bytes = 1u << 20;  // uncompressed records per chunk
  bool threaded = true;                // compress on a second thread
  bool chunk_crc = true;
  // /softarm/tip and /softarm/target: the first sample of each period (as the arm scene); 0: every
  // sample. README "MCAP export" has the measured cost of each.
  std::uint64_t pose_period_ns = kMcapViewPeriod_ns;
  // export_trial_mcap: called after each block of samples with the samples done so far.
  std::function<void(std::int64_t done)> progress;
};

class McapTrialWriter {
 public:
  // trial_id < 0: the state messages' trial_id is null (a run not stored as a trial). Without a
  // preset there is no scene (the chain is unknown). metadata: a Metadata record "trial".
  McapTrialWriter(McapWriter::Sink sink, const std::optional<control::Preset>& preset, std::int64_t trial_id,
                  const std::map<std::string, std::string>& metadata, const McapExportOptions& options = {});
  McapTrialWriter(const McapTrialWriter&) = delete;
  McapTrialWriter& operator=(const McapTrialWriter&) = delete;
  ~McapTrialWriter();

  // False once the sink refused bytes (stop producing).
  bool add_sample(const control::Sample& sample);
  // An event (`kind` and its JSON payload, as stored) at plant time t_s.
  bool add_event(std::string_view kind, std::string_view payload_json, double t_s);
  bool finish();

  bool ok() const noexcept;
  std::int64_t samples() const noexcept;
  std::uint64_t bytes_written() const noexcept;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// The trial's samples and events from the database (events in time order among the samples;
// an event without t_s at the first sample's time). Returns false (nothing written) if there is
// no such trial; true otherwise, also when the sink stopped the export. Throws what the
// database throws (db::DbError) once bytes may have gone.
bool export_trial_mcap(db::Database& db, std::int64_t trial_id, const McapWriter::Sink& sink,
                       const McapExportOptions& options = {});

}  // namespace softarm::server
