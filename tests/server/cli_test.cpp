#include "server/cli.hpp"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <string>
#include <vector>

namespace softarm::server {
namespace {

using ::testing::AllOf;
using ::testing::HasSubstr;
using ::testing::Not;

// The message of the CliError that parsing `args` throws ("" if none).
template <typename Parse>
std::string error_of(Parse parse, const std::vector<std::string>& args) {
  try {
    parse(args);
  } catch (const CliError& e) {
    return e.what();
  }
  return "";
}

std::string simulate_error(const std::vector<std::string>& args) { return error_of(parse_simulate, args); }
std::string check_gains_error(const std::vector<std::string>& args) { return error_of(parse_check_gains, args); }
std::string serve_error(const std::vector<std::string>& args) { return error_of(parse_serve, args); }
std::string emulate_error(const std::vector<std::string>& args) { return error_of(parse_emulate, args); }

TEST(ParseSimulate, DefaultsWithoutArguments) {
  const SimulateOptions o = parse_simulate({});
  EXPECT_EQ(o.preset, "paper-sim");
  EXPECT_EQ(o.estimator, control::EstimatorKind::kIntegral);
  EXPECT_EQ(o.rbfnn, "default");
  EXPECT_FALSE(o.target);
  EXPECT_TRUE(o.gains.empty());
  EXPECT_EQ(o.duration_s, 0.0);
  EXPECT_FALSE(o.force);
  EXPECT_TRUE(o.out.empty());
  EXPECT_TRUE(o.db.empty());
  EXPECT_FALSE(o.seed);
  EXPECT_FALSE(o.quiet);
  EXPECT_FALSE(o.mapping);
  EXPECT_FALSE(o.help);
}

TEST(ParseSimulate, PaperFig3Line) {
  const SimulateOptions o = parse_simulate({"--preset", "paper-sim", "--estimator", "integral", "--target", "0.5",
                                            "--duration", "150", "--force", "75,0.01,0,0", "--out", "paper-fig3.csv"});
  ASSERT_TRUE(o.target);
  EXPECT_EQ(*o.target, std::vector<double>{0.5});
  EXPECT_EQ(o.duration_s, 150.0);
  ASSERT_TRUE(o.force);
  EXPECT_EQ(o.force->t0_s, 75.0);
  EXPECT_EQ(o.force->force_n, control::Vec3(0.01, 0.0, 0.0));
  EXPECT_FALSE(o.force->duration_s);
  EXPECT_EQ(o.out, "paper-fig3.csv");
}

TEST(ParseSimulate, EveryOptionParses) {
  const SimulateOptions o =
      parse_simulate({"--preset=fma-2", "--estimator", "rbfnn", "--rbfnn", "paper", "--target", "0.01,-0.02,+3e-3",
                      "--gains", "kp=0.3, kI=4,alpha=0.5", "--duration=12.5", "--force", "1,0,0,-0.002,0.5", "--db",
                      "trials.db", "--seed", "42", "--quiet", "--mapping", "jacobian"});
  EXPECT_EQ(o.preset, "fma-2");
  EXPECT_EQ(o.estimator, control::EstimatorKind::kRbfnn);
  EXPECT_EQ(o.rbfnn, "paper");
  EXPECT_EQ(*o.target, (std::vector<double>{0.01, -0.02, 3e-3}));
  EXPECT_EQ(o.gains.size(), 3u);
  EXPECT_EQ(o.gains.at("kp"), 0.3);
  EXPECT_EQ(o.gains.at("ki"), 4.0);
  EXPECT_EQ(o.gains.at("alpha"), 0.5);
  EXPECT_EQ(o.duration_s, 12.5);
  EXPECT_EQ(o.force->force_n, control::Vec3(0.0, 0.0, -0.002));
  EXPECT_EQ(o.force->duration_s, 0.5);
  EXPECT_EQ(o.db, "trials.db");
  EXPECT_EQ(o.seed, 42u);
  EXPECT_TRUE(o.quiet);
  EXPECT_EQ(o.mapping, control::MappingKind::kJacobian);
  EXPECT_EQ(parse_simulate({"--mapping", "decoupled"}).mapping, control::MappingKind::kDecoupled);
  EXPECT_EQ(parse_simulate({"--estimator", "integral"}).estimator, control::EstimatorKind::kIntegral);
}

TEST(ParseSimulate, NegativeNumbersAreValuesNotOptions) {
  const SimulateOptions o = parse_simulate({"--target", "-0.5", "--force", "0,-1,0,0"});
  EXPECT_EQ(*o.target, std::vector<double>{-0.5});
  EXPECT_EQ(o.force->force_n.x(), -1.0);
}

TEST(ParseSimulate, HelpWinsOverEverything) {
  EXPECT_TRUE(parse_simulate({"--help"}).help);
  EXPECT_TRUE(parse_simulate({"--bogus", "-h"}).help);
  EXPECT_TRUE(parse_check_gains({"--help"}).help);
}

TEST(ParseSimulate, UnknownOptionIsNamedAndValidOnesListed) {
  const std::string e = simulate_error({"--tagret", "0.5"});
  EXPECT_THAT(e,
              AllOf(HasSubstr("unknown option '--tagret'"), HasSubstr("did you mean --target?"), HasSubstr("--preset"),
                    HasSubstr("--estimator"), HasSubstr("--duration"), HasSubstr("--mapping"), HasSubstr("--help")));
  EXPECT_THAT(simulate_error({"--frobnicate"}),
              AllOf(HasSubstr("'--frobnicate'"), ::testing::Not(HasSubstr("did you mean"))));
  EXPECT_THAT(simulate_error({"-x"}), HasSubstr("unknown option '-x'"));
  EXPECT_THAT(simulate_error({"paper-sim"}), HasSubstr("unexpected argument 'paper-sim'"));
}

TEST(ParseServe, TokenAndTimeScaleAreCheckedBeforeAnythingStarts) {
  EXPECT_EQ(serve_error({"--token", "abc-DEF_1.2~"}), "");
  EXPECT_THAT(serve_error({"--token", "short"}), HasSubstr("at least 8"));
  EXPECT_THAT(serve_error({"--token", "has space in it"}), HasSubstr("A-Z a-z 0-9 - . _ ~"));
  EXPECT_THAT(serve_error({"--token", "semi;colon!"}), HasSubstr("A-Z a-z 0-9 - . _ ~"));
  EXPECT_THAT(serve_error({"--plant", "hardware", "--config", "lab.json", "--time-scale", "5"}),
              HasSubstr("--time-scale applies to the simulated plant only"));
  EXPECT_EQ(serve_error({"--plant", "hardware", "--config", "lab.json"}), "");
}

TEST(ParseServe, FreeSpaceMarginAndAllowedHosts) {
  const ServeOptions o = parse_serve({"--min-free-mb", "128", "--allow-host", "lab-pc,lab-pc.example,10.0.0.7"});
  EXPECT_EQ(o.min_free_mb, 128.0);
  EXPECT_EQ(o.allow_hosts, (std::vector<std::string>{"lab-pc", "lab-pc.example", "10.0.0.7"}));
  EXPECT_EQ(parse_serve({}).min_free_mb, 64.0);
  EXPECT_THAT(serve_error({"--min-free-mb", "-1"}), HasSubstr("--min-free-mb must be in [0, 1e7]"));
  EXPECT_THAT(serve_error({"--allow-host", "a,,b"}), HasSubstr("--allow-host needs host names"));
  EXPECT_THAT(serve_error({"--allow-host", "evil/host"}), HasSubstr("not 'evil/host'"));
}

TEST(ParseServe, ShapingOnOrOffAsSimulate) {
  EXPECT_FALSE(parse_serve({}).shaping.has_value()) << "unset: the preset's";
  EXPECT_EQ(parse_serve({"--shaping", "off"}).shaping, false);
  EXPECT_EQ(parse_serve({"--shaping", "on"}).shaping, true);
  EXPECT_EQ(parse_simulate({"--shaping", "off"}).shaping, false);
  EXPECT_FALSE(parse_simulate({}).shaping.has_value());
  EXPECT_THAT(serve_error({"--shaping", "yes"}), HasSubstr("--shaping must be on or off, not 'yes'"));
  EXPECT_THAT(simulate_error({"--shaping", "1"}), HasSubstr("--shaping must be on or off"));
  EXPECT_THAT(serve_usage(), HasSubstr("--shaping on|off"));
  EXPECT_THAT(simulate_usage(), HasSubstr("--shaping on|off"));
}

TEST(ParseEmulate, SharesTheOptionRulesOfTheOtherCommands) {
  const EmulateOptions o =
      parse_emulate({"--preset=fma-1", "--tracker", "igtl", "--modbus-port", "1502", "--noise-mm", "0.2"});
  EXPECT_EQ(o.preset, "fma-1");
  EXPECT_EQ(o.tracker, "igtl");
  EXPECT_EQ(o.modbus_port, 1502);
  EXPECT_DOUBLE_EQ(o.noise_mm, 0.2);
  EXPECT_THAT(emulate_error({"--preset", "paper-sim"}), HasSubstr("no chambers"));
  EXPECT_THAT(emulate_error({"--preset", "fma-3"}), HasSubstr("presets: "));
  EXPECT_THAT(emulate_error({"--trakcer", "ndi"}), HasSubstr("did you mean --tracker?"));
  EXPECT_THAT(emulate_error({"--tracker", "ndi", "--tracker", "igtl"}), HasSubstr("--tracker"));
  EXPECT_THAT(emulate_error({"--modbus-port", "70000"}), HasSubstr("port number"));
  EXPECT_THAT(emulate_error({"--noise-mm", "-1"}), HasSubstr("[0, 10]"));
  EXPECT_TRUE(parse_emulate({"--bogus", "--help"}).help);  // help wins
}

TEST(ParseSimulate, MissingValueNamesTheOption) {
  EXPECT_THAT(simulate_error({"--target"}), HasSubstr("--target needs a value (X[,Y,Z])"));
  EXPECT_THAT(simulate_error({"--out", "--quiet"}), HasSubstr("--out needs a value"));
  EXPECT_THAT(simulate_error({"--duration="}), HasSubstr("--duration needs a value"));
  EXPECT_THAT(simulate_error({"--quiet=yes"}), HasSubstr("--quiet takes no value"));
}

TEST(ParseSimulate, RepeatedOptionIsAnError) {
  EXPECT_THAT(simulate_error({"--target", "0.1", "--target", "0.2"}), HasSubstr("--target given twice"));
}

TEST(ParseSimulate, UnknownPresetListsPresets) {
  EXPECT_THAT(simulate_error({"--preset", "fma-3"}), AllOf(HasSubstr("unknown preset 'fma-3'"), HasSubstr("paper-sim"),
                                                           HasSubstr("fma-1"), HasSubstr("fma-2")));
}

TEST(ParseSimulate, UnknownEstimatorAndSets) {
  EXPECT_THAT(simulate_error({"--estimator", "kalman"}),
              AllOf(HasSubstr("unknown estimator 'kalman'"), HasSubstr("integral"), HasSubstr("rbfnn-residual"),
                    HasSubstr("rbfnn-joint")));
  EXPECT_EQ(parse_simulate({"--estimator", "rbfnn-residual"}).estimator, control::EstimatorKind::kRbfnnResidual);
  EXPECT_EQ(parse_simulate({"--estimator", "rbfnn-joint"}).estimator, control::EstimatorKind::kRbfnnJoint);
  EXPECT_THAT(simulate_error({"--rbfnn", "custom"}),
              AllOf(HasSubstr("--rbfnn"), HasSubstr("'custom'"), HasSubstr("paper"), HasSubstr("default")));
  EXPECT_THAT(simulate_error({"--mapping", "coupled"}),
              AllOf(HasSubstr("--mapping"), HasSubstr("'coupled'"), HasSubstr("decoupled"), HasSubstr("jacobian")));
}

TEST(ParseSimulate, TargetRejectsWrongCountAndNonFinite) {
  EXPECT_THAT(simulate_error({"--target", "0.1,0.2"}), HasSubstr("1 value (x) or 3 (x,y,z)"));
  EXPECT_THAT(simulate_error({"--target", "0.1,0.2,0.3,0.4"}), HasSubstr("got 4"));
  EXPECT_THAT(simulate_error({"--target", "nan"}), HasSubstr("'nan' is not a finite number"));
  EXPECT_THAT(simulate_error({"--target", "0,inf,0"}), HasSubstr("'inf' is not a finite number"));
  EXPECT_THAT(simulate_error({"--target", "0,-Infinity,0"}), HasSubstr("not a finite number"));
  EXPECT_THAT(simulate_error({"--target", "1e999"}), HasSubstr("not a finite number"));
  EXPECT_THAT(simulate_error({"--target", "0.5m"}), HasSubstr("--target: '0.5m' is not a number"));
  EXPECT_THAT(simulate_error({"--target", "0.1,,0.3"}), HasSubstr("--target: empty value"));
}

TEST(ParseSimulate, GainsErrors) {
  EXPECT_THAT(simulate_error({"--gains", "kd=1"}),
              AllOf(HasSubstr("unknown gain 'kd'"), HasSubstr("kp"), HasSubstr("alpha"), HasSubstr("ki")));
  EXPECT_THAT(simulate_error({"--gains", "kp=-0.1"}), HasSubstr("kp must be >= 0"));
  EXPECT_THAT(simulate_error({"--gains", "kv=nan"}), HasSubstr("--gains: kv: 'nan' is not a finite number"));
  EXPECT_THAT(simulate_error({"--gains", "alpha=inf"}), HasSubstr("not a finite number"));
  EXPECT_THAT(simulate_error({"--gains", "km=0"}), HasSubstr("km must be > 0"));
  EXPECT_THAT(simulate_error({"--gains", "kp"}), HasSubstr("'kp' has no value"));
  EXPECT_THAT(simulate_error({"--gains", "kp=1,,kv=2"}), HasSubstr("empty entry"));
  EXPECT_THAT(simulate_error({"--gains", "ki=1,kI=2"}), HasSubstr("ki given twice"));
  EXPECT_THAT(simulate_error({"--gains", "kp=abc"}), HasSubstr("'abc' is not a number"));
}

TEST(ParseSimulate, DurationRange) {
  EXPECT_THAT(simulate_error({"--duration", "0"}), HasSubstr("--duration must be > 0"));
  EXPECT_THAT(simulate_error({"--duration", "-5"}), HasSubstr("--duration must be > 0"));
  EXPECT_THAT(simulate_error({"--duration", "2e6"}), HasSubstr("at most 1e6"));
  EXPECT_THAT(simulate_error({"--duration", "inf"}), HasSubstr("not a finite number"));
  EXPECT_THAT(simulate_error({"--duration", "nan"}), HasSubstr("not a finite number"));
  EXPECT_EQ(parse_simulate({"--duration", "1e6"}).duration_s, 1e6);
}

TEST(ParseSimulate, ForceErrors) {
  EXPECT_THAT(simulate_error({"--force", "75,0.01,0"}), HasSubstr("T0,FX,FY,FZ[,DURATION] (4 or 5 numbers), got 3"));
  EXPECT_THAT(simulate_error({"--force", "75,0.01,0,0,1,2"}), HasSubstr("got 6"));
  EXPECT_THAT(simulate_error({"--force", "-1,0,0,0"}), HasSubstr("T0 must be >= 0 s, got -1"));
  EXPECT_THAT(simulate_error({"--force", "0,0,0,0,0"}), HasSubstr("DURATION must be > 0 s"));
  EXPECT_THAT(simulate_error({"--force", "0,nan,0,0"}), HasSubstr("--force: 'nan' is not a finite number"));
}

TEST(ParseSimulate, SeedErrors) {
  EXPECT_THAT(simulate_error({"--seed", "-1"}), HasSubstr("--seed must be an integer"));
  EXPECT_THAT(simulate_error({"--seed", "1.5"}), HasSubstr("got '1.5'"));
  EXPECT_THAT(simulate_error({"--seed", "99999999999"}), HasSubstr("--seed"));
  EXPECT_EQ(parse_simulate({"--seed", "0"}).seed, 0u);
}

TEST(ParseSimulate, PlotTakesAFile) {
  EXPECT_EQ(parse_simulate({"--plot", "fig.png"}).plot, "fig.png");
  EXPECT_THAT(simulate_error({"--plot"}), HasSubstr("--plot needs a value (FILE)"));
}

TEST(ParseCheckGains, GoodAndBad) {
  const CheckGainsOptions o = parse_check_gains({"--preset", "fma-1", "--gains", "km=20,kv=1"});
  EXPECT_EQ(o.preset, "fma-1");
  EXPECT_EQ(o.gains.at("km"), 20.0);
  EXPECT_EQ(o.gains.at("kv"), 1.0);
  EXPECT_EQ(parse_check_gains({}).preset, "paper-sim");
  EXPECT_THAT(check_gains_error({"--target", "0.5"}), AllOf(HasSubstr("unknown option '--target' for check-gains"),
                                                            HasSubstr("--preset"), HasSubstr("--gains")));
  EXPECT_THAT(check_gains_error({"--preset", "nope"}), HasSubstr("unknown preset 'nope'"));
  EXPECT_THAT(check_gains_error({"--gains"}), HasSubstr("--gains needs a value"));
}

TEST(ApplyGains, ReplacesOnlyTheNamedGains) {
  const control::Gains base{.kp = 0.2, .km = 10.0, .kv = 10.0, .alpha = 1.0, .ki = 5.0};
  const control::Gains g = apply_gains(base, parse_gains("kI=7,alpha=0.8"));
  EXPECT_EQ(g.kp, 0.2);
  EXPECT_EQ(g.km, 10.0);
  EXPECT_EQ(g.kv, 10.0);
  EXPECT_EQ(g.alpha, 0.8);
  EXPECT_EQ(g.ki, 7.0);
  const control::Gains all = apply_gains(base, {{"kp", 1}, {"km", 2}, {"kv", 3}, {"alpha", 4}, {"ki", 5}});
  EXPECT_EQ(all.kp, 1.0);
  EXPECT_EQ(all.km, 2.0);
  EXPECT_EQ(all.kv, 3.0);
  EXPECT_EQ(all.alpha, 4.0);
  EXPECT_EQ(all.ki, 5.0);
  EXPECT_THROW(apply_gains(base, {{"gain", 1.0}}), CliError);
}

TEST(Usage, MentionsEveryOptionAndCommand) {
  const std::string s = simulate_usage();
  for (const char* flag : {"--preset", "--estimator", "--rbfnn", "--target", "--gains", "--duration", "--force",
                           "--out", "--db", "--plot", "--seed", "--mapping", "--quiet", "--help"}) {
    EXPECT_THAT(s, HasSubstr(flag));
  }
  EXPECT_THAT(s, Not(HasSubstr("later issue")));
  EXPECT_THAT(check_gains_usage(), AllOf(HasSubstr("--preset"), HasSubstr("--gains")));
  EXPECT_THAT(serve_usage(), AllOf(HasSubstr("--plant sim|hardware"), HasSubstr("--config")));
  EXPECT_THAT(usage(), AllOf(HasSubstr("simulate"), HasSubstr("check-gains"), HasSubstr("serve"), HasSubstr("emulate"),
                             HasSubstr("--version")));
}

}  // namespace
}  // namespace softarm::server
