// Maps over the workspace: which targets each estimator/mapping reaches, and how fast. The
// printed tables are the ones in the README.
#include <gtest/gtest.h>

#include <cstdio>

#include "tests/closed_loop/reach_support.hpp"

namespace softarm {
namespace {

using control::Vec3;

TEST(WorkspaceMap, Fma1) {
  const control::Preset preset = *control::find_preset("fma-1");
  std::printf("fma-1 integral: settle time (s) to 1 mm, rows theta1, columns phi1\n");
  int reached = 0;
  for (double th : {0.3, 0.6, 0.9, 1.2, 1.35}) {
    std::printf("theta %.2f:", th);
    for (double ph : {-1.2, -0.8, -0.4, 0.0, 0.4, 0.8, 1.2}) {
      server::RunSpec spec;
      spec.preset = preset;
      spec.target_m = testing::model_tip(preset, th, ph);
      spec.duration_s = 12.0;
      const auto r = testing::run_to(spec, 1e-3);
      std::printf(" %6.2f", r.settle_s);
      reached += r.settle_s <= 10.0;
    }
    std::printf("\n");
  }
  // All but the two upper corners (theta 1.35, |phi| 1.2: gravity and the pressure limit).
  EXPECT_GE(reached, 33);
}

TEST(WorkspaceMap, Fma2) {
  const control::Preset preset = *control::find_preset("fma-2");
  for (auto mapping : {control::MappingKind::kDecoupled, control::MappingKind::kJacobian}) {
    std::printf("fma-2 %s: settle time (s) to 1 mm, phi1 = 0.5; rows theta1, columns theta2\n",
                mapping == control::MappingKind::kDecoupled ? "decoupled" : "jacobian");
    int reached = 0;
    for (double th1 : {0.2, 0.5, 0.8, 1.1}) {
      std::printf("theta1 %.2f:", th1);
      for (double th2 : {0.2, 0.5, 0.8, 1.1}) {
        server::RunSpec spec;
        spec.preset = preset;
        spec.mapping = mapping;
        spec.target_m = testing::model_tip(preset, th1, 0.5, th2);
        spec.duration_s = 20.0;
        const auto r = testing::run_to(spec, 1e-3);
        std::printf(" %6.2f", r.settle_s);
        reached += r.settle_s <= 20.0;
      }
      std::printf("\n");
    }
    // The finding the README reports: Corollary 1's decoupled observers reach only a few of
    // these targets on this plant, the Jacobian variant all of them.
    if (mapping == control::MappingKind::kDecoupled) EXPECT_LT(reached, 8);
    else EXPECT_EQ(reached, 16);
  }
}

}  // namespace
}  // namespace softarm
