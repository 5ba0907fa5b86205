// Figures of stored trials (server/trial_figure.hpp): what plot.png?compare= and `softarm figure`
// draw from a database. The legend names every trial, the trial's preset picks the panels, the
// config's force gives the markers, and a missing or empty trial is a typed error.
#include "server/trial_figure.hpp"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cstdint>
#include <string>
#include <vector>

#include "control/presets.hpp"
#include "tests/temp_dir.hpp"

namespace softarm::server {
namespace {

using ::testing::ElementsAre;

std::int64_t store_trial(db::Database& database, const std::string& name, double target_m,
                         const std::string& config_json = "{}") {
  db::TrialInfo info;
  info.name = name;
  info.preset = "paper-sim";
  info.fmas = 1;
  info.config_json = config_json;
  const std::int64_t id = database.create_trial(info);
  std::vector<control::Sample> samples;
  for (int i = 0; i <= 2000; ++i) {
    control::Sample s;
    s.seq = i;
    s.t_s = 0.001 * i;
    s.fmas = 1;
    s.tip_m = control::Vec3(target_m * s.t_s / 2.0, 0.8, 0.0);
    s.target_m = control::Vec3(target_m, 0.8, 0.0);
    s.command[0].u = s.t_s;
    samples.push_back(s);
  }
  database.insert_samples(id, samples);
  database.finish_trial(id, db::TrialStatus::kCompleted, "{}", 0);
  return id;
}

std::vector<std::string> labels(const PlotPanel& panel) {
  std::vector<std::string> out;
  for (const PlotLegendEntry& e : panel.legend) out.push_back(e.label);
  return out;
}

class TrialFigure : public ::testing::Test {
 protected:
  softarm::testing::TempDir dir_{"softarm-trial-figure"};
  db::Database database_{dir_.file("trials.db")};
  const control::Preset fallback_ = *control::find_preset("fma-2");
};

TEST_F(TrialFigure, ThreeTrialsOverlaidEachNamedInTheLegend) {
  const std::int64_t a = store_trial(database_, "off", 0.3);
  const std::int64_t b = store_trial(database_, "on", 0.4);
  const std::int64_t c = store_trial(database_, "rbfnn", 0.5);
  const std::vector<std::int64_t> ids{a, b, c};
  const PlotFigure figure = render_stored_trials(database_, ids, "", PlotOptions{}, fallback_);
  ASSERT_EQ(figure.panels.size(), 2u);  // x only (paper-sim's preset, not the fallback's), u
  EXPECT_EQ(figure.panels[0].title, "x (m)");
  EXPECT_THAT(labels(figure.panels[0]),
              ElementsAre("x tip off", "x tip on", "x tip rbfnn", "x target off", "x target on", "x target rbfnn"));
  EXPECT_THAT(labels(figure.panels[1]), ElementsAre("u1 off", "u1 on", "u1 rbfnn"));
}

TEST_F(TrialFigure, SixTrialsFitOneFigureSevenDoNot) {
  std::vector<std::int64_t> ids;
  for (int i = 0; i < kMaxComparedTrials; ++i)
    ids.push_back(store_trial(database_, "t" + std::to_string(i), 0.1 * (i + 1)));
  EXPECT_EQ(kMaxComparedTrials, 6);
  const PlotFigure figure = render_stored_trials(database_, ids, "six", PlotOptions{}, fallback_);
  EXPECT_EQ(figure.panels[1].legend.size(), 6u);
  // Six distinct colours, one per trial.
  for (std::size_t i = 0; i < 6; ++i)
    for (std::size_t j = 0; j < i; ++j) EXPECT_NE(figure.panels[1].legend[i].rgb, figure.panels[1].legend[j].rgb);
  ids.push_back(store_trial(database_, "t7", 0.7));
  EXPECT_THROW(render_stored_trials(database_, ids, "seven", PlotOptions{}, fallback_), std::invalid_argument);
}

TEST_F(TrialFigure, ConfigGivesTheRbfnnSetAndTheForceMarkers) {
  const std::int64_t id = store_trial(
      database_, "", 0.5, R"({"rbfnn":"paper","force":{"t0_s":1.0,"force_n":[0.03,0,0.04],"duration_s":0.5}})");
  db::TrialRecord trial = *database_.get_trial(id);
  trial.estimator = control::EstimatorKind::kRbfnn;
  const FigureInfo info = stored_trial_info(trial, fallback_);
  EXPECT_EQ(info.name, "trial " + std::to_string(id));
  EXPECT_EQ(info.estimator, "rbfnn (paper)");
  ASSERT_EQ(info.events.size(), 2u);
  EXPECT_EQ(info.events[0].t_s, 1.0);
  EXPECT_EQ(info.events[0].label, "force on (0.05 N)");
  EXPECT_EQ(info.events[1].t_s, 1.5);
  EXPECT_EQ(info.events[1].label, "force off");
  // A config without them, or one that is not an object, gives none.
  trial.config_json = "[1]";
  EXPECT_TRUE(stored_trial_info(trial, fallback_).events.empty());
}

// A plan's trial: its plan_step events become the figure's markers, after the config's.
TEST_F(TrialFigure, PlanStepsAreMarkedAtTheirTimes) {
  const std::int64_t id = store_trial(database_, "plan", 0.5);
  const std::int64_t other = store_trial(database_, "no plan", 0.5);
  database_.add_event(id, "plan_step", R"({"index":0,"step":{"t_s":0,"target_m":[0.5,0,0]}})", 0.0);
  database_.add_event(id, "estop", "{}", 1.0);
  database_.add_event(id, "plan_step", R"({"index":1,"step":{"t_s":1.5,"estimator":"rbfnn"}})", 1.5);
  const FigureInfo info = with_plan_steps(database_, id, stored_trial_info(*database_.get_trial(id), fallback_));
  ASSERT_EQ(info.events.size(), 2u);
  EXPECT_EQ(info.events[0].t_s, 0.0);
  EXPECT_EQ(info.events[0].label, "step 0");
  EXPECT_EQ(info.events[1].t_s, 1.5);
  EXPECT_EQ(info.events[1].label, "step 1");
  EXPECT_TRUE(
      with_plan_steps(database_, other, stored_trial_info(*database_.get_trial(other), fallback_)).events.empty());
}

TEST_F(TrialFigure, MissingOrEmptyTrialIsATypedError) {
  const std::int64_t a = store_trial(database_, "a", 0.3);
  db::TrialInfo info;
  info.preset = "paper-sim";
  const std::int64_t empty = database_.create_trial(info);
  const auto kind_of = [&](std::int64_t id) {
    const std::vector<std::int64_t> ids{a, id};
    try {
      render_stored_trials(database_, ids, "", PlotOptions{}, fallback_);
    } catch (const StoredTrialError& e) {
      return e.kind();
    }
    ADD_FAILURE() << "no StoredTrialError for trial " << id;
    return StoredTrialError::Kind::kNotFound;
  };
  EXPECT_EQ(kind_of(99), StoredTrialError::Kind::kNotFound);
  EXPECT_EQ(kind_of(empty), StoredTrialError::Kind::kNoSamples);
}

}  // namespace
}  // namespace softarm::server
