#include "server/mcap_export.hpp"

#include <algorithm>
#include <cmath>
#include <vector>

#include "control/kinematics.hpp"
#include "control/presets.hpp"
#include "control/workspace.hpp"
#include "db/database.hpp"
#include "server/cli.hpp"
#include "server/foxglove_channels.hpp"

namespace softarm::server {

struct McapTrialWriter::Impl {
  McapWriter writer;
  std::optional<control::ChainModel> chain;
  std::vector<control::Vec3> workspace_m;
  std::int64_t trial_id;
  std::array<std::uint16_t, foxglove::kChannelCount> channel{};
  std::int64_t samples = 0;
  std::uint32_t scene_seq = 0, event_seq = 0;
  std::int64_t scene_slot = -1;  // the 20 ms slot of the last arm scene
  std::uint64_t pose_period_ns;
  std::int64_t pose_slot = -1;

  static McapWriterOptions writer_options(const McapExportOptions& o) {
    McapWriterOptions w;
    w.library = std::string("softarm ") + kVersion;
    w.zstd_level = o.zstd_level;
    w.chunk_bytes = o.chunk_bytes;
    w.threaded = o.threaded;
    w.chunk_crc = o.chunk_crc;
    return w;
  }

  Impl(McapWriter::Sink sink, const std::optional<control::Preset>& preset, std::int64_t id,
       const std::map<std::string, std::string>& metadata, const McapExportOptions& options)
      : writer(std::move(sink), writer_options(options)), trial_id(id), pose_period_ns(options.pose_period_ns) {
    if (preset) {
      chain = control::chain_model(*preset);
      workspace_m = control::workspace_samples(*preset);  // as GET /api/workspace
    }
    // One schema per channel (tip and target share foxglove.PoseInFrame).
    std::map<std::string_view, std::uint16_t> schema_ids;
    for (int i = 0; i < foxglove::kChannelCount; ++i) {
      const foxglove::Channel& c = foxglove::channels()[static_cast<std::size_t>(i)];
      auto [it, fresh] = schema_ids.try_emplace(c.schema_name, 0);
      if (fresh) it->second = writer.add_schema(c.schema_name, foxglove::kSchemaEncoding, c.schema);
      channel[static_cast<std::size_t>(i)] = writer.add_channel(it->second, c.topic, foxglove::kMessageEncoding);
    }
    if (!metadata.empty()) writer.add_metadata("trial", metadata);
  }

  std::uint16_t id(foxglove::ChannelIndex c) const { return channel[static_cast<std::size_t>(c)]; }
};

McapTrialWriter::McapTrialWriter(McapWriter::Sink sink, const std::optional<control::Preset>& preset,
                                 std::int64_t trial_id, const std::map<std::string, std::string>& metadata,
                                 const McapExportOptions& options)
    : impl_(std::make_unique<Impl>(std::move(sink), preset, trial_id, metadata, options)) {}

McapTrialWriter::~McapTrialWriter() = default;

bool McapTrialWriter::add_sample(const control::Sample& s) {
  Impl& d = *impl_;
  McapWriter& w = d.writer;
  const std::uint64_t t_ns = foxglove::to_ns(s.t_s);
  const auto seq = static_cast<std::uint32_t>(s.seq);
  if (d.chain && d.samples == 0) {
    foxglove::append_workspace_scene(*d.chain, d.workspace_m, t_ns,
                                     w.begin_message(d.id(foxglove::kScene), d.scene_seq++, t_ns, t_ns));
    w.end_message();
  }
  foxglove::append_state(s, d.trial_id, w.begin_message(d.id(foxglove::kState), seq, t_ns, t_ns));
  w.end_message();
  const std::int64_t pose_slot = d.pose_period_ns > 0 ? static_cast<std::int64_t>(t_ns / d.pose_period_ns) : d.samples;
  if (d.samples == 0 || pose_slot != d.pose_slot) {
    d.pose_slot = pose_slot;
    foxglove::append_pose(s.tip_m, t_ns, w.begin_message(d.id(foxglove::kTip), seq, t_ns, t_ns));
    w.end_message();
    foxglove::append_pose(s.target_m, t_ns, w.begin_message(d.id(foxglove::kTarget), seq, t_ns, t_ns));
    w.end_message();
  }
  if (d.chain) {
    // In whole nanoseconds, so a sample at 2.98 s starts its slot whatever 2.98 / 0.02 rounds to.
    const auto slot = static_cast<std::int64_t>(t_ns / kMcapViewPeriod_ns);
    if (d.samples == 0 || slot != d.scene_slot) {
      d.scene_slot = slot;
      foxglove::append_arm_scene(*d.chain, s, t_ns, w.begin_message(d.id(foxglove::kScene), d.scene_seq++, t_ns, t_ns));
      w.end_message();
    }
  }
  ++d.samples;
  return w.ok();
}

bool McapTrialWriter::add_event(std::string_view kind, std::string_view payload_json, double t_s) {
  Impl& d = *impl_;
  const std::uint64_t t_ns = foxglove::to_ns(t_s);
  foxglove::append_event_log(kind, payload_json, t_ns,
                             d.writer.begin_message(d.id(foxglove::kEvents), d.event_seq++, t_ns, t_ns));
  return d.writer.end_message();
}

bool McapTrialWriter::finish() { return impl_->writer.finish(); }
bool McapTrialWriter::ok() const noexcept { return impl_->writer.ok(); }
std::int64_t McapTrialWriter::samples() const noexcept { return impl_->samples; }
std::uint64_t McapTrialWriter::bytes_written() const noexcept { return impl_->writer.bytes_written(); }

bool export_trial_mcap(db::Database& db, std::int64_t trial_id, const McapWriter::Sink& sink,
                       const McapExportOptions& options) {
  const std::optional<db::TrialRecord> trial = db.get_trial(trial_id);
  if (!trial) return false;
  std::vector<db::EventRecord> events = db.list_events(trial_id);
  const std::optional<std::pair<double, double>> range = db.time_range(trial_id);
  const double first_t_s = range ? range->first : 0.0;
  for (db::EventRecord& e : events)
    if (!e.t_s) e.t_s = first_t_s;
  std::stable_sort(events.begin(), events.end(),
                   [](const db::EventRecord& a, const db::EventRecord& b) { return *a.t_s < *b.t_s; });

  const std::map<std::string, std::string> metadata = {
      {"id", std::to_string(trial->id)},
      {"name", trial->name},
      {"status", db::to_string(trial->status)},
      {"started_at", trial->started_at},
      {"ended_at", trial->ended_at.value_or("")},
      {"preset", trial->preset},
      {"plant", trial->plant},
      {"estimator", control::to_string(trial->estimator)},
      {"fmas", std::to_string(trial->fmas)},
      {"config", trial->config_json},
      {"metrics", trial->metrics_json.value_or("null")},
  };
  std::optional<control::Preset> preset = control::find_preset(trial->preset);
  // The chain drawn is the logged one (a preset's FMA count may differ from an old trial's).
  if (preset && preset->fmas != trial->fmas) preset.reset();
  McapTrialWriter writer(sink, preset, trial_id, metadata, options);
  std::size_t next_event = 0;
  db.for_each_sample_block(trial_id, [&](std::span<const control::Sample> block) {
    for (const control::Sample& s : block) {
      while (next_event < events.size() && *events[next_event].t_s <= s.t_s) {
        const db::EventRecord& e = events[next_event++];
        writer.add_event(e.kind, e.payload_json, *e.t_s);
      }
      writer.add_sample(s);
    }
    if (options.progress) options.progress(writer.samples());
    return writer.ok();
  });
  for (; next_event < events.size() && writer.ok(); ++next_event)
    writer.add_event(events[next_event].kind, events[next_event].payload_json, *events[next_event].t_s);
  if (writer.ok()) writer.finish();
  return true;
}

}  // namespace softarm::server
