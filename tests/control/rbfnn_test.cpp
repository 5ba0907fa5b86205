#include "control/rbfnn.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>

namespace softarm::control {
namespace {

RbfnnParams default_params() {
  return RbfnnParams{.name = "default", .neurons = 7, .centre_lo = 0.0, .centre_hi = 1.0,
                     .width = 1.0 / 6.0, .first_batch = 200, .batch = 50, .window = 400,
                     .normalise = true, .ridge = 1e-8, .affine = true};
}

TEST(Rbfnn, NoFitBeforeFirstBatchThenFitsASmoothInverseMap) {
  Rbfnn net;
  net.configure(default_params(), 0.0, 0.6);  // x in [0, 0.6] m
  // theta = asin(x / 0.6): the n = 1 inverse map x = L sin(theta) with L = 0.6
  auto theta_of = [](double x) { return std::asin(x / 0.6); };
  for (int i = 0; i < 199; ++i) {
    const double x = 0.55 * (i % 37) / 36.0;
    EXPECT_FALSE(net.add(x, theta_of(x)));
  }
  EXPECT_FALSE(net.fitted());
  EXPECT_TRUE(net.add(0.3, theta_of(0.3)));  // the 200th pair: first fit
  ASSERT_TRUE(net.fitted());
  for (double x : {0.05, 0.2, 0.35, 0.5}) EXPECT_NEAR(net.predict(x), theta_of(x), 5e-3) << x;
  // then a refit every 50 pairs
  for (int i = 0; i < 49; ++i) EXPECT_FALSE(net.add(0.1, theta_of(0.1)));
  EXPECT_TRUE(net.add(0.1, theta_of(0.1)));
}

TEST(Rbfnn, SlidingWindowForgetsOldPairs) {
  Rbfnn net;
  net.configure(default_params(), 0.0, 1.0);
  for (int i = 0; i < 400; ++i) net.add((i % 41) / 40.0, 1.0);
  EXPECT_NEAR(net.predict(0.5), 1.0, 1e-3);
  // 400 new pairs fill the window: the old map is gone.
  for (int i = 0; i < 400; ++i) net.add((i % 41) / 40.0, 2.0);
  EXPECT_NEAR(net.predict(0.5), 2.0, 1e-3);
}

TEST(Rbfnn, PaperParameterSetHasOneEffectiveParameter) {
  // c = 0, rho = 1, m = 2 on x in metres: both neurons are exp(-x^2/2), so the fitted map is
  // w * exp(-x^2/2): it can match one operating point, not the slope of the inverse map.
  Rbfnn net;
  net.configure(RbfnnParams{.name = "paper", .neurons = 2, .centre_lo = 0.0, .centre_hi = 0.0,
                            .width = 1.0, .first_batch = 100, .batch = 100, .window = 100,
                            .normalise = false, .ridge = 1e-9, .affine = false},
                0.0, 1.0);
  for (int i = 0; i < 100; ++i) net.add(0.5, 0.6);
  ASSERT_TRUE(net.fitted());
  EXPECT_NEAR(net.predict(0.5), 0.6, 1e-6);
  // prediction elsewhere follows exp(-x^2/2) / exp(-0.125), not the true map
  EXPECT_NEAR(net.predict(0.0), 0.6 / std::exp(-0.125), 1e-6);
}

TEST(Rbfnn, RejectsBadParameters) {
  Rbfnn net;
  RbfnnParams p = default_params();
  p.neurons = 0;
  EXPECT_THROW(net.configure(p, 0, 1), std::invalid_argument);
  p = default_params();
  p.window = kMaxRbfnnWindow + 1;
  EXPECT_THROW(net.configure(p, 0, 1), std::invalid_argument);
  p = default_params();
  p.width = 0.0;
  EXPECT_THROW(net.configure(p, 0, 1), std::invalid_argument);
}

TEST(Rbfnn, IgnoresNonFinitePairs) {
  Rbfnn net;
  net.configure(default_params(), 0.0, 1.0);
  EXPECT_FALSE(net.add(std::nan(""), 1.0));
  EXPECT_EQ(net.pairs_seen(), 0);
}

}  // namespace
}  // namespace softarm::control
