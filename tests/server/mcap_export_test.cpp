#include "server/mcap_export.hpp"

#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include <cmath>
#include <map>
#include <set>
#include <string>
#include <vector>

#include "db/database.hpp"
#include "server/foxglove_channels.hpp"
#include "tests/server/mcap_reader.hpp"
#include "tests/temp_dir.hpp"
#include "tests/trial_rows.hpp"

namespace softarm::server {
namespace {

namespace mcap = softarm::testing::mcap;
using Json = nlohmann::json;

// The benchmarks' fma-2 sample at 1 kHz with a true tip, one NaN column (theta_hat2) to see null.
control::Sample make_sample(std::int64_t seq) {
  control::Sample s = bench::make_sample(seq);
  s.fma[1].theta_hat_rad = NAN;
  return s;
}

class McapExport : public ::testing::Test {
 protected:
  static constexpr std::int64_t kSamples = 3000;  // 3 s at 1 kHz

  void SetUp() override {
    db_.emplace(dir_.file("trials.db"));
    db::TrialInfo info;
    info.name = "mcap";
    info.preset = "fma-2";
    info.fmas = 2;
    info.true_tip = true;
    info.config_json = R"({"gains":{"kp":1}})";
    trial_ = db_->create_trial(info);
    std::vector<control::Sample> samples;
    for (std::int64_t i = 0; i < kSamples; ++i) samples.push_back(make_sample(i));
    db_->insert_samples(trial_, samples);
    db_->add_event(trial_, "trial_started", R"({"name":"mcap"})");  // no t_s: at the first sample
    db_->add_event(trial_, "estop", R"({"source":"api"})", 1.5);
    db_->add_event(trial_, "trial", R"({"status":"failed","reason":"x"})", 9.0);  // after the last sample
    db_->finish_trial(trial_, db::TrialStatus::kCompleted, "{}", 0);
  }

  std::string exported(const McapExportOptions& options = {}) {
    std::string file;
    EXPECT_TRUE(export_trial_mcap(
        *db_, trial_,
        [&](std::string_view b) {
          file.append(b);
          return true;
        },
        options));
    return file;
  }

  softarm::testing::TempDir dir_{"softarm-mcap"};
  std::optional<db::Database> db_;
  std::int64_t trial_ = 0;
};

// The messages of `c` by topic (pointers into c: not for a temporary).
std::map<std::string, std::vector<const mcap::Message*>> by_topic(const mcap::Contents&& c) = delete;
std::map<std::string, std::vector<const mcap::Message*>> by_topic(const mcap::Contents& c) {
  std::map<std::string, std::vector<const mcap::Message*>> out;
  for (const mcap::Message& m : c.messages) out[c.topics.at(m.channel_id)].push_back(&m);
  return out;
}

Json number_or_null(double v) { return std::isfinite(v) ? Json(v) : Json(nullptr); }

TEST_F(McapExport, StateIsOnePerSampleWithTheSamplesFieldsAndPlantTime) {
  const std::string file = exported();
  const mcap::Contents contents = mcap::read_all(file);
  const auto topics = by_topic(contents);
  const auto& state = topics.at("/softarm/state");
  ASSERT_EQ(state.size(), static_cast<std::size_t>(kSamples));
  for (std::int64_t i = 0; i < kSamples; ++i) {
    const mcap::Message& m = *state[static_cast<std::size_t>(i)];
    const control::Sample s = make_sample(i);
    EXPECT_EQ(m.log_ns, foxglove::to_ns(s.t_s));
    EXPECT_EQ(m.publish_ns, m.log_ns);
    EXPECT_EQ(m.sequence, static_cast<std::uint32_t>(i));
    const Json j = Json::parse(m.data);
    ASSERT_EQ(j["seq"], i);
    EXPECT_EQ(j["t_s"], s.t_s);
    EXPECT_EQ(j["trial_id"], trial_);
    EXPECT_EQ(j["mode"], "running");
    EXPECT_EQ(j["tip_m"], Json::array({s.tip_m.x(), s.tip_m.y(), s.tip_m.z()}));
    EXPECT_EQ(j["true_tip_m"], Json::array({s.true_tip_m.x(), s.true_tip_m.y(), s.true_tip_m.z()}));
    ASSERT_EQ(j["segments"].size(), 2u);
    for (std::size_t f = 0; f < 2; ++f) {
      EXPECT_EQ(j["segments"][f]["theta_hat_rad"], number_or_null(s.fma[f].theta_hat_rad));
      EXPECT_EQ(j["segments"][f]["u"], s.command[f].u);
      EXPECT_EQ(j["segments"][f]["pressure_kpa"][1], s.command[f].pressure_kpa[1]);
    }
  }
  EXPECT_EQ(contents.schema_of_channel.at(1), "softarm.State");
}

TEST_F(McapExport, TipAndTargetPerSampleSceneAt50HzWorkspaceOnceEventsInTime) {
  const std::string file = exported();
  const mcap::Contents contents = mcap::read_all(file);
  const auto topics = by_topic(contents);
  // Tip and target at 50 Hz, as live: the first sample of each 20 ms.
  ASSERT_EQ(topics.at("/softarm/tip").size(), 150u);
  ASSERT_EQ(topics.at("/softarm/target").size(), 150u);
  const Json tip = Json::parse(topics.at("/softarm/tip")[7]->data);
  EXPECT_EQ(topics.at("/softarm/tip")[7]->log_ns, 140'000'000u);
  EXPECT_EQ(topics.at("/softarm/tip")[7]->sequence, 140u);
  EXPECT_EQ(tip["pose"]["position"]["x"], make_sample(140).tip_m.x());
  EXPECT_EQ(tip["frame_id"], "base");
  EXPECT_EQ(Json::parse(topics.at("/softarm/target")[7]->data)["pose"]["position"]["z"], make_sample(140).target_m.z());

  // The scene: the workspace first (once), then the arm at each 20 ms: 3 s -> 150 updates.
  const auto& scene = topics.at("/softarm/scene");
  ASSERT_EQ(scene.size(), 1u + 150u);
  EXPECT_EQ(Json::parse(scene[0]->data)["entities"][0]["id"], "workspace");
  EXPECT_GT(Json::parse(scene[0]->data)["entities"][0]["spheres"].size(), 100u);
  std::set<std::uint64_t> arm_times;
  for (std::size_t i = 1; i < scene.size(); ++i) {
    EXPECT_EQ(Json::parse(scene[i]->data)["entities"][0]["id"], "arm");
    arm_times.insert(scene[i]->log_ns);
  }
  EXPECT_EQ(arm_times.size(), 150u);
  EXPECT_EQ(*arm_times.begin(), 0u);
  EXPECT_TRUE(arm_times.count(20'000'000u));
  EXPECT_TRUE(arm_times.count(2'980'000'000u));

  const auto& events = topics.at("/softarm/events");
  ASSERT_EQ(events.size(), 3u);
  EXPECT_EQ(events[0]->log_ns, 0u);  // no t_s: the first sample's time
  EXPECT_EQ(events[1]->log_ns, 1'500'000'000u);
  EXPECT_EQ(events[2]->log_ns, 9'000'000'000u);
  const Json log = Json::parse(events[2]->data);
  EXPECT_EQ(log["level"], static_cast<int>(foxglove::LogLevel::kError));
  EXPECT_NE(log["message"].get<std::string>().find("reason=x"), std::string::npos);
  // Written in time order: the estop event sits among the samples of t = 1.5 s.
  for (std::size_t i = 1; i < contents.messages.size(); ++i)
    ASSERT_LE(contents.messages[i - 1].log_ns, contents.messages[i].log_ns) << i;
}

TEST_F(McapExport, TipAndTargetEverySampleWhenAsked) {
  McapExportOptions options;
  options.pose_period_ns = 0;
  const mcap::Contents contents = mcap::read_all(exported(options));  // the messages point into it
  const auto topics = by_topic(contents);
  ASSERT_EQ(topics.at("/softarm/tip").size(), static_cast<std::size_t>(kSamples));
  ASSERT_EQ(topics.at("/softarm/target").size(), static_cast<std::size_t>(kSamples));
  EXPECT_EQ(Json::parse(topics.at("/softarm/tip")[7]->data)["pose"]["position"]["x"], make_sample(7).tip_m.x());
}

TEST_F(McapExport, SameBytesEveryTimeThreadedOrNot) {
  McapExportOptions inline_options;
  inline_options.threaded = false;
  EXPECT_EQ(exported(), exported(inline_options));
}

TEST_F(McapExport, UnknownTrialWritesNothing) {
  int calls = 0;
  EXPECT_FALSE(export_trial_mcap(*db_, trial_ + 1, [&](std::string_view) { return ++calls > 0; }));
  EXPECT_EQ(calls, 0);
}

TEST_F(McapExport, ASinkThatStopsEndsTheExportEarly) {
  McapExportOptions options;
  options.chunk_bytes = 16 * 1024;
  int calls = 0;
  std::int64_t last_progress = 0;
  options.progress = [&](std::int64_t done) { last_progress = done; };
  EXPECT_TRUE(export_trial_mcap(
      *db_, trial_, [&](std::string_view) { return ++calls < 3; }, options));
  EXPECT_EQ(calls, 3);
  EXPECT_LT(last_progress, kSamples);  // it stopped reading too
}

TEST_F(McapExport, MetadataNamesTheTrial) {
  const std::string file = exported();
  const mcap::Footer footer = mcap::read_footer(file);
  int found = 0;
  for (const mcap::Record& r : mcap::records(file, 8, 0x0F)) {
    if (r.op != 0x0C) continue;
    mcap::Cursor c(r.body);
    EXPECT_EQ(c.string(), "trial");
    const auto meta = c.string_map();
    EXPECT_EQ(meta.at("id"), std::to_string(trial_));
    EXPECT_EQ(meta.at("preset"), "fma-2");
    EXPECT_EQ(meta.at("config"), R"({"gains":{"kp":1}})");
    ++found;
  }
  EXPECT_EQ(found, 1);
  EXPECT_GT(footer.summary_start, 0u);
}

}  // namespace
}  // namespace softarm::server
