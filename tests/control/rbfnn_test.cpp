#include "control/rbfnn.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <memory>
#include <stdexcept>

#include "tests/allocation_counter.hpp"

namespace softarm::control {
namespace {

RbfnnParams default_params() {
  return RbfnnParams{.set = RbfnnSet::kDefault,
                     .neurons = 7,
                     .centre_lo = 0.0,
                     .centre_hi = 1.0,
                     .width = 1.0 / 6.0,
                     .first_batch = 200,
                     .batch = 50,
                     .window = 400,
                     .normalise = true,
                     .ridge = 1e-8,
                     .affine = true};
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
  net.configure(RbfnnParams{.set = RbfnnSet::kPaper,
                            .neurons = 2,
                            .centre_lo = 0.0,
                            .centre_hi = 0.0,
                            .width = 1.0,
                            .first_batch = 100,
                            .batch = 100,
                            .window = 100,
                            .normalise = false,
                            .ridge = 1e-9,
                            .affine = false},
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

// --- rbfnn-joint: one network, several inputs and outputs -----------------------------------

// A smooth map of the box [0, 0.02] x [0.01, 0.03] x [-0.01, 0.01] m (FMA sized) to three joint
// variables, of the kind an inverse kinematics gives: curved and coupled.
JointRbfnn::Output smooth_map(const JointRbfnn::Input& x_m) {
  const double u = x_m[0] / 0.02, v = (x_m[1] - 0.01) / 0.02, w = (x_m[2] + 0.01) / 0.02;
  return JointRbfnn::Output(0.2 + 1.0 * u + 0.3 * v * v, std::sin(1.5 * w - 0.7) * (0.5 + 0.5 * u),
                            0.8 * v - 0.4 * u * w);
}

// Points spread over the box (a fixed low-discrepancy sequence, so the test is repeatable).
JointRbfnn::Input box_point(int i) {
  const double a = std::fmod(0.5 + i * 0.6180339887, 1.0), b = std::fmod(0.5 + i * 0.7548776662, 1.0),
               c = std::fmod(0.5 + i * 0.5698402910, 1.0);
  return JointRbfnn::Input(0.02 * a, 0.01 + 0.02 * b, -0.01 + 0.02 * c);
}

TEST(JointRbfnn, DefaultSetOnThreeInputsIsAFourCubedGridWithWidthEqualToItsSpacing) {
  const JointLayout layout = joint_layout(default_params(), 3);
  EXPECT_EQ(layout.grid, 4);              // 4^3 = 64 Gaussians, the bound
  EXPECT_EQ(layout.neurons, 64 + 1 + 3);  // with bias and linear terms
  EXPECT_NEAR(layout.width, 1.0 / 3.0, 1e-12);
  EXPECT_EQ(joint_layout(default_params(), 2).grid, 7);  // 49 <= 64: the set's own 7 per input
  EXPECT_NEAR(joint_layout(default_params(), 2).width, 1.0 / 6.0, 1e-12);
  EXPECT_EQ(joint_layout(default_params(), 1).neurons, 7 + 2);
}

TEST(JointRbfnn, FitsASmoothMultivariableMapFromPairs) {
  auto net = std::make_unique<JointRbfnn>();
  RbfnnParams params = default_params();
  params.first_batch = 1500;
  params.window = 2000;
  net->configure(params, 3, 3, JointRbfnn::Input(0.0, 0.01, -0.01), JointRbfnn::Input(0.02, 0.03, 0.01));
  for (int i = 0; i < 1499; ++i) EXPECT_FALSE(net->add(box_point(i), smooth_map(box_point(i))));
  EXPECT_FALSE(net->fitted());
  EXPECT_TRUE(net->add(box_point(1499), smooth_map(box_point(1499))));  // first fit
  ASSERT_TRUE(net->fitted());
  double worst = 0.0;
  for (int i = 5000; i < 5200; ++i) {  // points not in the data
    const JointRbfnn::Input x = box_point(i);
    worst = std::max(worst, (net->predict(x) - smooth_map(x)).cwiseAbs().maxCoeff());
  }
  EXPECT_LT(worst, 0.02);  // rad, over outputs spanning ~1.5 rad
  EXPECT_TRUE(net->covers(JointRbfnn::Input(0.01, 0.02, 0.0)));
  EXPECT_FALSE(net->covers(JointRbfnn::Input(0.03, 0.02, 0.0)));  // x beyond the data
}

TEST(JointRbfnn, AddAndRefitAllocateNothing) {
  auto net = std::make_unique<JointRbfnn>();
  RbfnnParams params = default_params();
  params.first_batch = 100;
  params.batch = 20;
  params.window = 150;
  net->configure(params, 3, 3, JointRbfnn::Input(0.0, 0.01, -0.01), JointRbfnn::Input(0.02, 0.03, 0.01));
  const long before = testing::t_allocations;
  int fits = 0;
  double sum = 0.0;
  for (int i = 0; i < 400; ++i) {  // the window fills and slides; 16 fits
    fits += net->add(box_point(i), smooth_map(box_point(i))) ? 1 : 0;
    sum += net->predict(box_point(i + 1))[0];
  }
  EXPECT_EQ(testing::t_allocations, before);
  EXPECT_EQ(fits, 16);
  EXPECT_TRUE(std::isfinite(sum));
}

TEST(JointRbfnn, RejectsBadParametersAndIgnoresNonFinitePairs) {
  auto net = std::make_unique<JointRbfnn>();
  const JointRbfnn::Input lo = JointRbfnn::Input::Zero(), hi = JointRbfnn::Input::Ones();
  EXPECT_THROW(net->configure(default_params(), 4, 3, lo, hi), std::invalid_argument);
  EXPECT_THROW(net->configure(default_params(), 3, 0, lo, hi), std::invalid_argument);
  RbfnnParams p = default_params();
  p.width = 0.0;
  EXPECT_THROW(net->configure(p, 3, 3, lo, hi), std::invalid_argument);
  net->configure(default_params(), 3, 3, lo, hi);
  EXPECT_FALSE(net->add(JointRbfnn::Input(std::nan(""), 0.0, 0.0), JointRbfnn::Output::Zero()));
  EXPECT_EQ(net->pairs_seen(), 0);
}

}  // namespace
}  // namespace softarm::control
