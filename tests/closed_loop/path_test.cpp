// Moving setpoints on the simulated plant (issue 10, item 1): a sine and a circle, on fma-1 and
// fma-2, run as `softarm simulate --path ... --out FILE` runs them; the CSV's target columns hold
// the path at every tick and its tip follows within the stated RMS after the first period.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "control/path.hpp"
#include "control/presets.hpp"
#include "server/cli.hpp"
#include "server/simulation.hpp"
#include "tests/closed_loop/model_tip.hpp"
#include "tests/temp_dir.hpp"

namespace softarm {
namespace {

using control::Vec3;

struct Csv {
  std::map<std::string, std::size_t> column;
  std::vector<std::vector<double>> rows;
  double at(std::size_t row, const std::string& name) const { return rows[row][column.at(name)]; }
};

Csv read_csv(const std::string& file) {
  std::ifstream in(file);
  Csv csv;
  std::string line;
  std::getline(in, line);
  std::stringstream header(line);
  std::string name;
  for (std::size_t i = 0; std::getline(header, name, ','); ++i) csv.column[name] = i;
  while (std::getline(in, line)) {
    std::vector<double> row;
    std::stringstream fields(line);
    std::string field;
    while (std::getline(fields, field, ',')) {
      char* end = nullptr;
      row.push_back(std::strtod(field.c_str(), &end));  // mode / estimator names read as 0
    }
    csv.rows.push_back(std::move(row));
  }
  return csv;
}

struct Tracked {
  std::array<double, 3> rms_m{};  // true tip - target, after the first period
  double target_error_m = 0.0;    // largest |CSV target - path(t)|
  std::size_t rows = 0;
};

// Runs the path on the preset like `softarm simulate --preset P --target C --path SPEC
// --duration D --out FILE`, then reads the CSV.
Tracked run(const std::string& preset_name, const Vec3& center, const server::PathSpec& spec, double duration_s) {
  const control::Preset preset = *control::find_preset(preset_name);
  testing::TempDir dir("softarm-path");
  server::SimulateOptions o;
  o.preset = preset_name;
  o.target = std::vector<double>{center.x(), center.y(), center.z()};
  o.path = spec;
  o.duration_s = duration_s;
  o.out = dir.file("run.csv").string();
  o.quiet = true;
  EXPECT_EQ(server::run_simulate(o), 0);
  const Csv csv = read_csv(o.out);
  // The path as the run completes it (unregulated coordinates from the model at the centre).
  const server::CheckedTarget c = server::checked_target(preset, {center.x(), center.y(), center.z()});
  const control::Path path = server::checked_path(
      preset, spec.kind == control::PathKind::kSine
                  ? control::Path::sine(spec.axis, spec.amplitude_m, spec.period_s, 0.0, c.target_m)
                  : control::Path::circle(spec.axis, spec.axis_b, spec.amplitude_m, spec.period_s, 0.0, c.target_m));
  Tracked out;
  out.rows = csv.rows.size();
  std::array<double, 3> sum{};
  std::size_t n = 0;
  const char* axis[] = {"x", "y", "z"};
  for (std::size_t r = 0; r < csv.rows.size(); ++r) {
    const double t = csv.at(r, "t_s");
    const Vec3 target(csv.at(r, "target_x_m"), csv.at(r, "target_y_m"), csv.at(r, "target_z_m"));
    out.target_error_m = std::max(out.target_error_m, (target - path.at(t)).norm());
    if (t < spec.period_s) continue;
    ++n;
    for (int k = 0; k < 3; ++k) {
      const double e = csv.at(r, std::string("true_tip_") + axis[k] + "_m") - target[k];
      sum[k] += e * e;
    }
  }
  for (int k = 0; k < 3; ++k) out.rms_m[k] = n ? std::sqrt(sum[k] / static_cast<double>(n)) : NAN;
  return out;
}

server::PathSpec sine_x(double amplitude_m, double period_s) {
  server::PathSpec s;
  s.kind = control::PathKind::kSine;
  s.axis = 0;
  s.amplitude_m = amplitude_m;
  s.period_s = period_s;
  return s;
}

server::PathSpec circle_xz(double radius_m, double period_s) {
  server::PathSpec s;
  s.kind = control::PathKind::kCircle;
  s.axis = 0;
  s.axis_b = 2;
  s.amplitude_m = radius_m;
  s.period_s = period_s;
  return s;
}

// Stated bounds (README, "Moving setpoints"): RMS of the true tip about the moving target over
// the second period, per regulated coordinate.
constexpr double kFma1RmsBound_m = 0.75e-3;  // measured: 0.48 mm (sine x), 0.41 mm (circle z)
constexpr double kFma2RmsBound_m = 1.0e-3;   // measured: 0.56 mm (sine y), 0.55 mm (circle y)

TEST(PathTracking, Fma1SineAndCircle) {
  const control::Preset p = *control::find_preset("fma-1");
  const Vec3 center = testing::model_tip(p, 0.6, 0.3);
  for (const server::PathSpec& spec : {sine_x(0.002, 8.0), circle_xz(0.0015, 8.0)}) {
    const Tracked t = run("fma-1", center, spec, 16.0);
    EXPECT_EQ(t.rows, 16000u);
    EXPECT_LT(t.target_error_m, 1e-12);
    for (int k : {0, 2}) EXPECT_LE(t.rms_m[k], kFma1RmsBound_m) << control::to_string(spec.kind) << " axis " << k;
    std::cout << control::to_string(spec.kind) << " fma-1 rms x " << t.rms_m[0] * 1e3 << " z " << t.rms_m[2] * 1e3
              << " mm\n";
  }
}

TEST(PathTracking, Fma2SineAndCircle) {
  const control::Preset p = *control::find_preset("fma-2");
  const Vec3 center = testing::model_tip(p, 0.6, 0.0, 0.6);
  for (const server::PathSpec& spec : {sine_x(0.002, 8.0), circle_xz(0.0015, 8.0)}) {
    const Tracked t = run("fma-2", center, spec, 16.0);
    EXPECT_EQ(t.rows, 16000u);
    EXPECT_LT(t.target_error_m, 1e-12);
    for (int k : {0, 1, 2}) EXPECT_LE(t.rms_m[k], kFma2RmsBound_m) << control::to_string(spec.kind) << " axis " << k;
    std::cout << control::to_string(spec.kind) << " fma-2 rms x " << t.rms_m[0] * 1e3 << " y " << t.rms_m[1] * 1e3
              << " z " << t.rms_m[2] * 1e3 << " mm\n";
  }
}

TEST(PathTracking, APathStartedMidRunBeginsAtItsTimeZeroAndAPointEndsIt) {
  // What a plan step {"t_s": 1, "path": {...}} does on SimulatedRun.
  const control::Preset p = *control::find_preset("fma-1");
  server::RunSpec spec;
  spec.preset = p;
  spec.target_m = testing::model_tip(p, 0.6, 0.3);
  spec.duration_s = 4.0;
  server::SimulatedRun run(spec);
  control::Sample s;
  while (s.t_s < 0.999) run.step(s);
  const control::Path sine = control::Path::sine(0, 0.002, 1.0, 0.0, run.target());
  run.set_path(sine);
  const control::Path& used = *run.path();
  double worst = 0.0;
  while (s.t_s < 2.999) {
    run.step(s);
    worst = std::max(worst, (s.target_m - used.at(s.t_s - 1.0)).norm());
  }
  EXPECT_LT(worst, 1e-12);
  const control::RunMetrics m = run.metrics();
  ASSERT_TRUE(m.tracking.active);
  EXPECT_EQ(m.tracking.samples, 1000);  // from path time 1 s (its first period) to 2 s
  EXPECT_TRUE(std::isfinite(m.tracking.axis[0].lag_s));
  const Vec3 hold = s.target_m;
  run.set_target(hold);
  run.step(s);
  run.step(s);
  EXPECT_NEAR(s.target_m.x(), hold.x(), 1e-12);  // the regulated coordinates stay (y is the model's)
  EXPECT_NEAR(s.target_m.z(), hold.z(), 1e-12);
  EXPECT_FALSE(run.path());
}

}  // namespace
}  // namespace softarm
