// The findings of the README's workspace maps, on a small grid each: which targets each
// mapping reaches. The full maps are `softarm sweep` runs (README "Workspace maps" gives the
// commands); this runs the same sweep engine.
#include <gtest/gtest.h>

#include <cstdio>

#include "control/presets.hpp"
#include "server/sweep.hpp"
#include "tests/closed_loop/model_tip.hpp"

namespace softarm {
namespace {

std::vector<server::SweepRun> grid_runs(const std::vector<control::Vec3>& targets) {
  std::vector<server::SweepRun> runs;
  for (const control::Vec3& t : targets) {
    server::SweepRun run;
    run.index = runs.size();
    run.target_index = static_cast<int>(runs.size());
    run.target_m = t;
    runs.push_back(run);
  }
  return runs;
}

TEST(WorkspaceMap, Fma1ReachesAllButTheUpperCorners) {
  server::SweepSettings settings;
  settings.preset = *control::find_preset("fma-1");
  settings.duration_s = 12.0;
  std::vector<control::Vec3> targets;
  for (double th : {0.6, 1.35})
    for (double ph : {-1.2, 0.0, 1.2}) targets.push_back(testing::model_tip(settings.preset, th, ph));
  const auto rows = server::run_sweep(settings, grid_runs(targets), 0);
  for (std::size_t i = 0; i < rows.size(); ++i) {
    std::printf("fma-1 integral target %zu: settle %.2f s\n", i, rows[i].settle_s);
    // theta 1.35 with |phi| 1.2 (targets 3 and 5): gravity and the pressure limit; the rest reach.
    if (i == 3 || i == 5)
      EXPECT_FALSE(rows[i].reached) << i;
    else
      EXPECT_TRUE(rows[i].reached) << i;
  }
}

TEST(WorkspaceMap, Fma2DecoupledMissesWhereJacobianReaches) {
  server::SweepSettings settings;
  settings.preset = *control::find_preset("fma-2");
  settings.duration_s = 20.0;
  std::vector<control::Vec3> targets;
  for (double th1 : {0.2, 1.1})
    for (double th2 : {0.2, 1.1}) targets.push_back(testing::model_tip(settings.preset, th1, 0.5, th2));
  for (auto mapping : {control::MappingKind::kDecoupled, control::MappingKind::kJacobian}) {
    settings.mapping = mapping;
    const auto rows = server::run_sweep(settings, grid_runs(targets), 0);
    int reached = 0;
    for (const server::SweepResult& r : rows) reached += r.reached;
    std::printf("fma-2 %s: %d of 4 reached\n", mapping == control::MappingKind::kDecoupled ? "decoupled" : "jacobian",
                reached);
    // The finding the README reports: Corollary 1's decoupled observers reach only a few of
    // these targets on this plant, the Jacobian variant all of them.
    if (mapping == control::MappingKind::kDecoupled)
      EXPECT_LT(reached, 2);
    else
      EXPECT_EQ(reached, 4);
  }
}

}  // namespace
}  // namespace softarm
