#include "server/cli.hpp"

#include <algorithm>
#include <array>
#include <cctype>
#include <charconv>
#include <cmath>
#include <fstream>
#include <functional>
#include <limits>
#include <set>
#include <sstream>
#include <string_view>

#include "control/presets.hpp"
#include "server/plot.hpp"
#include "server/requests.hpp"

namespace softarm::server {
namespace {

std::string join(const std::vector<std::string>& items, std::string_view sep = ", ") {
  std::string out;
  for (const std::string& item : items) {
    if (!out.empty()) out += sep;
    out += item;
  }
  return out;
}

std::string_view trim(std::string_view s) {
  while (!s.empty() && std::isspace(static_cast<unsigned char>(s.front()))) s.remove_prefix(1);
  while (!s.empty() && std::isspace(static_cast<unsigned char>(s.back()))) s.remove_suffix(1);
  return s;
}

std::string lower(std::string_view s) {
  std::string out(s);
  for (char& c : out) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return out;
}

std::size_t edit_distance(std::string_view a, std::string_view b) {
  std::vector<std::size_t> row(b.size() + 1);
  for (std::size_t j = 0; j <= b.size(); ++j) row[j] = j;
  for (std::size_t i = 1; i <= a.size(); ++i) {
    std::size_t diagonal = row[0];
    row[0] = i;
    for (std::size_t j = 1; j <= b.size(); ++j) {
      const std::size_t up = row[j];
      row[j] = std::min({row[j] + 1, row[j - 1] + 1, diagonal + (a[i - 1] == b[j - 1] ? 0 : 1)});
      diagonal = up;
    }
  }
  return row[b.size()];
}

// `what` names the value in messages, e.g. "--duration" or "--force: FX".
double parse_number(std::string_view text, const std::string& what) {
  const std::string_view t = trim(text);
  std::string_view digits = t;
  if (!digits.empty() && digits.front() == '+') digits.remove_prefix(1);
  double value = 0.0;
  const auto result = std::from_chars(digits.data(), digits.data() + digits.size(), value);
  if (digits.empty() || result.ec == std::errc::invalid_argument || result.ptr != digits.data() + digits.size()) {
    throw CliError(what + ": '" + std::string(t) + "' is not a number");
  }
  if (result.ec == std::errc::result_out_of_range || !std::isfinite(value)) {
    throw CliError(what + ": '" + std::string(t) + "' is not a finite number");
  }
  return value;
}

// Shortest form that reads back the same: "-1", not std::to_string's "-1.000000".
std::string format_number(double value) {
  char buffer[32];
  const auto result = std::to_chars(buffer, buffer + sizeof buffer, value);
  return std::string(buffer, result.ptr);
}

std::vector<double> parse_numbers(const std::string& text, const std::string& what) {
  std::vector<double> values;
  std::string_view rest = text;
  while (true) {
    const std::size_t comma = rest.find(',');
    const std::string_view item = rest.substr(0, comma);
    if (trim(item).empty()) throw CliError(what + ": empty value in '" + text + "'");
    values.push_back(parse_number(item, what));
    if (comma == std::string_view::npos) break;
    rest.remove_prefix(comma + 1);
  }
  return values;
}

// One option of a subcommand; metavar == nullptr for flags that take no value.
struct OptionSpec {
  std::string_view name;
  const char* metavar;
  std::function<void(const std::string&)> apply;
};

void parse_options(const std::string& command, const std::vector<std::string>& args,
                   const std::vector<OptionSpec>& specs, bool& help) {
  // Help wins over anything else on the line, even a bad option, as users expect.
  if (std::any_of(args.begin(), args.end(), [](const std::string& a) { return a == "-h" || a == "--help"; })) {
    help = true;
    return;
  }
  std::set<std::string_view> seen;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& arg = args[i];
    if (arg.size() < 2 || arg[0] != '-') {
      throw CliError("unexpected argument '" + arg + "' for " + command + " (options start with --; see softarm " +
                     command + " --help)");
    }
    const std::size_t eq = arg.find('=');
    const std::string name = arg.substr(0, eq);
    const auto spec = std::find_if(specs.begin(), specs.end(), [&](const OptionSpec& s) { return s.name == name; });
    if (spec == specs.end()) {
      std::vector<std::string> valid;
      std::string suggestion;
      std::size_t best = 3;  // suggest only close misspellings
      for (const OptionSpec& s : specs) {
        valid.emplace_back(s.name);
        const std::size_t d = edit_distance(name, s.name);
        if (d < best) {
          best = d;
          suggestion = s.name;
        }
      }
      valid.emplace_back("--help");
      throw CliError("unknown option '" + name + "' for " + command +
                     (suggestion.empty() ? std::string() : " (did you mean " + suggestion + "?)") +
                     "; valid options: " + join(valid));
    }
    if (!seen.insert(spec->name).second) {
      throw CliError(name + " given twice");
    }
    if (spec->metavar == nullptr) {
      if (eq != std::string::npos) throw CliError(name + " takes no value");
      spec->apply({});
      continue;
    }
    std::string value;
    if (eq != std::string::npos) {
      value = arg.substr(eq + 1);
    } else if (i + 1 < args.size() && args[i + 1].compare(0, 2, "--") != 0) {
      value = args[++i];
    }
    if (value.empty()) {
      throw CliError(name + " needs a value (" + spec->metavar + ")");
    }
    spec->apply(value);
  }
}

void check_preset(const std::string& name) {
  const std::vector<std::string> names = control::preset_names();
  if (std::find(names.begin(), names.end(), name) == names.end()) {
    throw CliError("unknown preset '" + name + "'; presets: " + join(names));
  }
}

std::string canonical_gain(std::string_view name) {
  std::string n = lower(trim(name));
  return control::find_gain(n) ? n : std::string();
}

std::string gain_list() {
  std::vector<std::string> names;
  for (const control::GainField& g : control::kGainFields) names.emplace_back(g.name == "ki" ? "ki (or kI)" : g.name);
  return join(names);
}

}  // namespace

std::map<std::string, double> parse_gains(const std::string& text) {
  std::map<std::string, double> gains;
  std::string_view rest = text;
  while (true) {
    const std::size_t comma = rest.find(',');
    const std::string_view item = trim(rest.substr(0, comma));
    if (item.empty()) throw CliError("--gains: empty entry in '" + text + "' (expected name=value,...)");
    const std::size_t eq = item.find('=');
    if (eq == std::string_view::npos) {
      throw CliError("--gains: '" + std::string(item) + "' has no value (expected name=value, e.g. kp=0.2)");
    }
    const std::string_view raw_name = trim(item.substr(0, eq));
    const std::string name = canonical_gain(raw_name);
    if (name.empty()) {
      throw CliError("--gains: unknown gain '" + std::string(raw_name) + "'; gains: " + gain_list());
    }
    const std::string what = "--gains: " + name;
    const double value = parse_number(item.substr(eq + 1), what);
    if (value < 0.0) throw CliError(what + " must be >= 0, got " + std::string(trim(item.substr(eq + 1))));
    // km scales the desired inertia M_d = km M and divides kv; zero has no meaning.
    if (name == "km" && value == 0.0) throw CliError(what + " must be > 0 (M_d = km M)");
    if (!gains.emplace(name, value).second) throw CliError(what + " given twice");
    if (comma == std::string_view::npos) break;
    rest.remove_prefix(comma + 1);
  }
  return gains;
}

control::Gains apply_gains(control::Gains base, const std::map<std::string, double>& gains) {
  for (const auto& [raw_name, value] : gains) {
    const control::GainField* field = control::find_gain(canonical_gain(raw_name));
    if (!field) throw CliError("unknown gain '" + raw_name + "'; gains: " + gain_list());
    base.*field->member = value;
  }
  return base;
}

namespace {

// --path: see PathSpec.
PathSpec parse_path_spec(const std::string& text) {
  std::vector<std::string> parts;
  std::size_t begin = 0;
  while (true) {
    const std::size_t comma = text.find(',', begin);
    parts.emplace_back(trim(text.substr(begin, comma == std::string::npos ? std::string::npos : comma - begin)));
    if (comma == std::string::npos) break;
    begin = comma + 1;
  }
  const std::string forms =
      "sine,AXIS,AMPLITUDE_M,PERIOD_S (AXIS x|y|z), circle,PLANE,RADIUS_M,PERIOD_S (PLANE xy|xz|yz) or "
      "waypoints,FILE.csv[,linear|min-jerk]";
  PathSpec p;
  const std::string& kind = parts[0];
  if (kind == "waypoints") {
    if (parts.size() != 2 && parts.size() != 3) throw CliError("--path waypoints takes FILE.csv[,linear|min-jerk]");
    if (parts[1].empty()) throw CliError("--path waypoints: FILE.csv is empty");
    p.kind = control::PathKind::kWaypoints;
    p.file = parts[1];
    if (parts.size() == 3) {
      if (parts[2] == "min-jerk")
        p.interpolation = control::Interpolation::kMinJerk;
      else if (parts[2] != "linear")
        throw CliError("--path waypoints: interpolation must be linear or min-jerk, got '" + parts[2] + "'");
    }
    return p;
  }
  if (kind != "sine" && kind != "circle") throw CliError("--path must be " + forms + ", got '" + text + "'");
  if (parts.size() != 4) throw CliError("--path " + kind + " takes 3 values after the kind: " + forms);
  p.kind = kind == "sine" ? control::PathKind::kSine : control::PathKind::kCircle;
  const std::string& where = parts[1];
  if (p.kind == control::PathKind::kSine) {
    if (where != "x" && where != "y" && where != "z")
      throw CliError("--path sine: AXIS must be x, y or z, got '" + where + "'");
    p.axis = where[0] - 'x';
  } else {
    if (where != "xy" && where != "xz" && where != "yz")
      throw CliError("--path circle: PLANE must be xy, xz or yz, got '" + where + "'");
    p.axis = where[0] - 'x';
    p.axis_b = where[1] - 'x';
  }
  const std::string size_name = p.kind == control::PathKind::kSine ? "AMPLITUDE_M" : "RADIUS_M";
  p.amplitude_m = parse_number(parts[2], "--path " + kind + ": " + size_name);
  if (p.amplitude_m < 0.0) throw CliError("--path " + kind + ": " + size_name + " must be >= 0 m, got " + parts[2]);
  p.period_s = parse_number(parts[3], "--path " + kind + ": PERIOD_S");
  if (!(p.period_s > 0.0)) throw CliError("--path " + kind + ": PERIOD_S must be > 0 s, got " + parts[3]);
  return p;
}

}  // namespace

namespace {

// Every data row of a CSV file with a header row (blank lines skipped) as numbers, with "OPTION:
// FILE line N" for its messages; `what` is the option ("--path waypoints"), `columns` its columns
// ("t_s,x_m,y_m,z_m").
void for_each_csv_row(const std::string& file, const std::string& what, const std::string& columns,
                      const std::function<void(const std::string& where, const std::vector<double>& row)>& take) {
  std::ifstream in(file);
  if (!in) throw CliError(what + ": cannot read '" + file + "'");
  std::string line;
  int number = 0;
  bool header = false;
  while (std::getline(in, line)) {
    ++number;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (trim(line).empty()) continue;
    if (!header) {  // the header row: its names are not checked beyond being there
      header = true;
      continue;
    }
    const std::string where = what + ": " + file + " line " + std::to_string(number);
    std::vector<double> v;
    try {
      v = parse_numbers(line, where);
    } catch (const CliError& e) {
      throw CliError(std::string(e.what()) + " (columns " + columns + ")");
    }
    take(where, v);
  }
}

}  // namespace

std::vector<control::Waypoint> read_waypoints_csv(const std::string& file) {
  std::vector<control::Waypoint> points;
  for_each_csv_row(file, "--path waypoints", "t_s,x_m,y_m,z_m",
                   [&](const std::string& where, const std::vector<double>& v) {
                     if (v.size() != 4)
                       throw CliError(where + ": 4 columns t_s,x_m,y_m,z_m, got " + std::to_string(v.size()));
                     if (v[0] < 0.0) throw CliError(where + ": t_s must be >= 0");
                     if (!points.empty() && !(v[0] > points.back().t_s))
                       throw CliError(where + ": t_s must be later than the line before");
                     points.push_back({v[0], control::Vec3(v[1], v[2], v[3])});
                   });
  if (points.empty())
    throw CliError("--path waypoints: " + file + " has no waypoints (a header row, then t_s,x_m,y_m,z_m)");
  return points;
}

namespace {

// --force T0,FX,FY,FZ[,DURATION] (simulate and sweep).
ForceSpec parse_force_spec(const std::string& v) {
  const std::vector<double> f = parse_numbers(v, "--force");
  if (f.size() != 4 && f.size() != 5) {
    throw CliError("--force takes T0,FX,FY,FZ[,DURATION] (4 or 5 numbers), got " + std::to_string(f.size()));
  }
  if (f[0] < 0.0) throw CliError("--force: T0 must be >= 0 s, got " + format_number(f[0]));
  ForceSpec force;
  force.t0_s = f[0];
  force.force_n = control::Vec3(f[1], f[2], f[3]);
  if (f.size() == 5) {
    if (f[4] <= 0.0) throw CliError("--force: DURATION must be > 0 s, got " + format_number(f[4]));
    force.duration_s = f[4];
  }
  return force;
}

double parse_duration(const std::string& v) {
  const double d = parse_number(v, "--duration");
  if (d <= 0.0) throw CliError("--duration must be > 0 s, got " + std::string(trim(v)));
  if (d > kMaxSimulateDuration_s) throw CliError("--duration must be at most 1e6 s, got " + std::string(trim(v)));
  return d;
}

unsigned parse_seed(const std::string& v) {
  const std::string_view t = trim(v);
  unsigned long long n = 0;
  const auto r = std::from_chars(t.data(), t.data() + t.size(), n);
  if (t.empty() || r.ec != std::errc{} || r.ptr != t.data() + t.size() || n > std::numeric_limits<unsigned>::max()) {
    throw CliError("--seed must be an integer from 0 to " + std::to_string(std::numeric_limits<unsigned>::max()) +
                   ", got '" + v + "'");
  }
  return static_cast<unsigned>(n);
}

control::MappingKind parse_mapping(const std::string& v) {
  if (v == "decoupled") return control::MappingKind::kDecoupled;
  if (v == "jacobian") return control::MappingKind::kJacobian;
  throw CliError("--mapping: unknown mapping '" + v + "'; mappings: decoupled, jacobian");
}

}  // namespace

bool parse_on_off(const std::string& flag, const std::string& value) {
  if (value == "on") return true;
  if (value == "off") return false;
  throw CliError(flag + " must be on or off, not '" + value + "'");
}

SimulateOptions parse_simulate(const std::vector<std::string>& args) {
  SimulateOptions o;
  const std::vector<OptionSpec> specs = {
      {"--preset", "P",
       [&](const std::string& v) {
         check_preset(v);
         o.preset = v;
       }},
      {"--estimator", "integral|rbfnn|rbfnn-residual|rbfnn-joint",
       [&](const std::string& v) {
         const auto kind = control::estimator_from_string(v);
         if (!kind) throw CliError("unknown estimator '" + v + "'; estimators: " + control::estimator_names());
         o.estimator = *kind;
         o.estimator_given = true;
       }},
      {"--rbfnn", "paper|default",
       [&](const std::string& v) {
         if (v != "paper" && v != "default") {
           throw CliError("--rbfnn: unknown parameter set '" + v + "'; sets: paper, default");
         }
         o.rbfnn = v;
       }},
      {"--target", "X[,Y,Z]",
       [&](const std::string& v) {
         std::vector<double> t = parse_numbers(v, "--target");
         if (t.size() != 1 && t.size() != 3) {
           throw CliError("--target takes 1 value (x) or 3 (x,y,z) in metres, got " + std::to_string(t.size()));
         }
         o.target = std::move(t);
       }},
      {"--gains", "kp=..,km=..,kv=..,alpha=..,ki=..", [&](const std::string& v) { o.gains = parse_gains(v); }},
      {"--path", "sine,AXIS,AMPLITUDE_M,PERIOD_S|circle,PLANE,RADIUS_M,PERIOD_S|waypoints,FILE.csv",
       [&](const std::string& v) { o.path = parse_path_spec(v); }},
      {"--duration", "S", [&](const std::string& v) { o.duration_s = parse_duration(v); }},
      {"--force", "T0,FX,FY,FZ[,DURATION]", [&](const std::string& v) { o.force = parse_force_spec(v); }},
      {"--out", "FILE", [&](const std::string& v) { o.out = v; }},
      {"--db", "FILE", [&](const std::string& v) { o.db = v; }},
      {"--mcap", "FILE", [&](const std::string& v) { o.mcap = v; }},
      {"--plot", "FILE", [&](const std::string& v) { o.plot = v; }},
      {"--name", "NAME", [&](const std::string& v) { o.name = v; }},
      {"--seed", "N", [&](const std::string& v) { o.seed = parse_seed(v); }},
      {"--quiet", nullptr, [&](const std::string&) { o.quiet = true; }},
      {"--anti-windup", "on|off", [&](const std::string& v) { o.anti_windup = parse_on_off("--anti-windup", v); }},
      {"--shaping", "on|off", [&](const std::string& v) { o.shaping = parse_on_off("--shaping", v); }},
      {"--mapping", "decoupled|jacobian", [&](const std::string& v) { o.mapping = parse_mapping(v); }},
      {"--plan", "FILE", [&](const std::string& v) { o.plan = v; }},
  };
  parse_options("simulate", args, specs, o.help);
  if (!o.plan.empty() && !o.help) {
    // The plan names these itself; two sources for one setting would leave the reader guessing.
    std::vector<std::string> clashing;
    for (const std::string& arg : args) {
      const std::string name = arg.substr(0, arg.find('='));
      if (name == "--preset" || name == "--target" || name == "--duration" || name == "--force" || name == "--path")
        clashing.push_back(name);
    }
    if (!clashing.empty())
      throw CliError("--plan sets the preset, duration, targets, paths and forces itself; drop " + join(clashing) +
                     " (--estimator, --rbfnn, --gains and --seed apply to a plan's run)");
  }
  return o;
}

CheckGainsOptions parse_check_gains(const std::vector<std::string>& args) {
  CheckGainsOptions o;
  const std::vector<OptionSpec> specs = {
      {"--preset", "P",
       [&](const std::string& v) {
         check_preset(v);
         o.preset = v;
       }},
      {"--gains", "kp=..,km=..,kv=..,alpha=..,ki=..", [&](const std::string& v) { o.gains = parse_gains(v); }},
  };
  parse_options("check-gains", args, specs, o.help);
  return o;
}

ServeOptions parse_serve(const std::vector<std::string>& args) {
  ServeOptions o;
  const std::vector<OptionSpec> specs = {
      {"--preset", "P",
       [&](const std::string& v) {
         check_preset(v);
         o.preset = v;
       }},
      {"--plant", "sim|hardware",
       [&](const std::string& v) {
         if (v != "sim" && v != "hardware") throw CliError("--plant must be sim or hardware, not '" + v + "'");
         o.plant = v;
       }},
      {"--config", "FILE", [&](const std::string& v) { o.config = v; }},
      {"--listen", "HOST:PORT",
       [&](const std::string& v) {
         const std::size_t colon = v.rfind(':');
         if (colon == std::string::npos || colon == 0 || colon + 1 == v.size())
           throw CliError("--listen needs HOST:PORT, e.g. 127.0.0.1:8080, not '" + v + "'");
         std::string host = v.substr(0, colon);
         if (host.size() > 2 && host.front() == '[' && host.back() == ']') host = host.substr(1, host.size() - 2);
         const double port = parse_number(v.substr(colon + 1), "--listen port");
         if (port < 0 || port > 65535 || port != std::floor(port))
           throw CliError("--listen port must be 0..65535, not '" + v.substr(colon + 1) + "'");
         o.listen_host = host;
         o.listen_port = static_cast<unsigned short>(port);
       }},
      {"--db", "FILE", [&](const std::string& v) { o.db = v; }},
      {"--token", "T",
       [&](const std::string& v) {
         if (v.size() < 8) throw CliError("--token must have at least 8 characters");
         // It goes verbatim into URLs, cookies and headers (the server checks the same).
         for (const char c : v)
           if (!std::isalnum(static_cast<unsigned char>(c)) && c != '-' && c != '.' && c != '_' && c != '~')
             throw CliError("--token may hold only A-Z a-z 0-9 - . _ ~");
         o.token = v;
       }},
      {"--time-scale", "X",
       [&](const std::string& v) {
         const double x = parse_number(v, "--time-scale");
         if (!(x > 0.0) || x > 100.0) throw CliError("--time-scale must be in (0, 100], not '" + v + "'");
         o.time_scale = x;
       }},
      {"--web-root", "DIR", [&](const std::string& v) { o.web_root = v; }},
      {"--allow-host", "NAME[,NAME]",
       [&](const std::string& v) {
         std::size_t from = 0;
         for (;;) {
           const std::size_t comma = v.find(',', from);
           const std::string name = v.substr(from, comma == std::string::npos ? std::string::npos : comma - from);
           if (name.empty() || name.size() > 253)
             throw CliError("--allow-host needs host names, e.g. lab-pc,lab-pc.example");
           for (const char c : name)
             if (!std::isalnum(static_cast<unsigned char>(c)) && c != '-' && c != '.' && c != ':' && c != '[' &&
                 c != ']')
               throw CliError("--allow-host takes host names or addresses, not '" + name + "'");
           o.allow_hosts.push_back(name);
           if (comma == std::string::npos) break;
           from = comma + 1;
         }
       }},
      {"--shaping", "on|off", [&](const std::string& v) { o.shaping = parse_on_off("--shaping", v); }},
      {"--min-free-mb", "MB",
       [&](const std::string& v) {
         const double mb = parse_number(v, "--min-free-mb");
         if (!(mb >= 0.0) || mb > 1e7) throw CliError("--min-free-mb must be in [0, 1e7], not '" + v + "'");
         o.min_free_mb = mb;
       }},
  };
  parse_options("serve", args, specs, o.help);
  if (o.plant == "hardware" && o.config.empty()) throw CliError("--plant hardware needs --config lab.json");
  if (o.plant == "hardware" && o.time_scale != 1.0) throw CliError("--time-scale applies to the simulated plant only");
  return o;
}

FigureOptions parse_figure(const std::vector<std::string>& args) {
  FigureOptions o;
  const auto size = [](const std::string& v, const char* what) {
    const double px = parse_number(v, what);
    if (px != std::floor(px) || px < kMinPlotSize_px || px > kMaxPlotSize_px) {
      throw CliError(std::string(what) + " must be a whole number of pixels from " + std::to_string(kMinPlotSize_px) +
                     " to " + std::to_string(kMaxPlotSize_px) + ", not '" + v + "'");
    }
    return static_cast<int>(px);
  };
  const std::vector<OptionSpec> specs = {
      {"--db", "FILE", [&](const std::string& v) { o.db = v; }},
      {"--trials", "ID[,ID...]",
       [&](const std::string& v) {
         for (const double id : parse_numbers(v, "--trials")) {
           if (id != std::floor(id) || id < 1 || id > 9e15) {
             throw CliError("--trials takes trial ids (whole numbers >= 1), not '" + format_number(id) + "'");
           }
           const auto n = static_cast<std::int64_t>(id);
           if (std::find(o.trials.begin(), o.trials.end(), n) != o.trials.end()) {
             throw CliError("--trials: trial " + std::to_string(n) + " given twice");
           }
           o.trials.push_back(n);
         }
         if (o.trials.size() > static_cast<std::size_t>(kMaxComparedTrials)) {
           throw CliError("--trials takes at most " + std::to_string(kMaxComparedTrials) + " trials, got " +
                          std::to_string(o.trials.size()));
         }
       }},
      {"--out", "FILE.png", [&](const std::string& v) { o.out = v; }},
      {"--title", "T", [&](const std::string& v) { o.title = v; }},
      {"--width", "W", [&](const std::string& v) { o.width_px = size(v, "--width"); }},
      {"--height", "H", [&](const std::string& v) { o.height_px = size(v, "--height"); }},
      {"--signals", "LIST",
       [&](const std::string& v) {
         try {
           parse_plot_signals(v);
         } catch (const std::invalid_argument& e) {
           throw CliError(std::string("--signals: ") + e.what());
         }
         o.signals = v;
       }},
  };
  parse_options("figure", args, specs, o.help);
  if (o.help) return o;
  if (o.db.empty()) throw CliError("figure needs --db FILE (the database the trials are in)");
  if (o.trials.empty()) throw CliError("figure needs --trials ID[,ID...] (see the trial ids of softarm simulate --db)");
  if (o.out.empty()) throw CliError("figure needs --out FILE.png");
  return o;
}

ExportOptions parse_export(const std::vector<std::string>& args) {
  ExportOptions o;
  bool trial_given = false;
  const std::vector<OptionSpec> specs = {
      {"--db", "FILE", [&](const std::string& v) { o.db = v; }},
      {"--trial", "ID",
       [&](const std::string& v) {
         const double id = parse_number(v, "--trial");
         if (id != std::floor(id) || id < 1 || id > 9e15)
           throw CliError("--trial takes a trial id (a whole number >= 1), not '" + v + "'");
         o.trial = static_cast<std::int64_t>(id);
         trial_given = true;
       }},
      {"--mcap", "OUT.mcap", [&](const std::string& v) { o.mcap = v; }},
      {"--csv", "OUT.csv", [&](const std::string& v) { o.csv = v; }},
      {"--json", "OUT.json", [&](const std::string& v) { o.json = v; }},
      {"--quiet", nullptr, [&](const std::string&) { o.quiet = true; }},
  };
  parse_options("export", args, specs, o.help);
  if (o.help) return o;
  if (o.db.empty()) throw CliError("export needs --db FILE (the database the trial is in)");
  if (!trial_given) throw CliError("export needs --trial ID (see the trial ids of softarm simulate --db)");
  if (o.mcap.empty() && o.csv.empty() && o.json.empty())
    throw CliError("export needs an output: --mcap OUT.mcap, --csv OUT.csv or --json OUT.json");
  return o;
}

TuneOptions parse_tune(const std::vector<std::string>& args) {
  TuneOptions o;
  const auto non_negative = [](const std::string& v, const char* what) {
    const double x = parse_number(v, what);
    if (x < 0.0) throw CliError(std::string(what) + " must be >= 0, not '" + v + "'");
    return x;
  };
  const auto whole = [](const std::string& v, const char* what, double lo, double hi) {
    const double x = parse_number(v, what);
    if (x != std::floor(x) || x < lo || x > hi)
      throw CliError(std::string(what) + " must be a whole number from " + format_number(lo) + " to " +
                     format_number(hi) + ", not '" + v + "'");
    return x;
  };
  const std::vector<OptionSpec> specs = {
      {"--preset", "P",
       [&](const std::string& v) {
         check_preset(v);
         o.preset = v;
       }},
      {"--estimator", "E",
       [&](const std::string& v) {
         const std::optional<control::EstimatorKind> kind = control::estimator_from_string(v);
         if (!kind) throw CliError("unknown estimator '" + v + "'; estimators: " + control::estimator_names());
         o.estimator = *kind;
         o.estimator_given = true;
       }},
      {"--targets", "FILE.csv", [&](const std::string& v) { o.targets = v; }},
      {"--plan", "FILE.json", [&](const std::string& v) { o.plan = v; }},
      {"--duration", "S",
       [&](const std::string& v) {
         const double d = parse_number(v, "--duration");
         if (!(d > 0.0) || d > kMaxSimulateDuration_s)
           throw CliError("--duration must be in (0, " + format_number(kMaxSimulateDuration_s) + "], not '" + v + "'");
         o.duration_s = d;
       }},
      {"--jobs", "N", [&](const std::string& v) { o.jobs = static_cast<int>(whole(v, "--jobs", 1, 1024)); }},
      {"--budget", "RUNS",
       [&](const std::string& v) { o.budget = static_cast<int>(whole(v, "--budget", 1, kMaxTuneBudgetRuns)); }},
      {"--out", "DIR", [&](const std::string& v) { o.out = v; }},
      {"--seed", "N",
       [&](const std::string& v) { o.seed = static_cast<unsigned>(whole(v, "--seed", 0, 4294967295.0)); }},
      {"--miss-penalty", "S",
       [&](const std::string& v) { o.weights.miss_penalty_s = non_negative(v, "--miss-penalty"); }},
      {"--overshoot-weight", "S_PER_PCT",
       [&](const std::string& v) { o.weights.overshoot_s_per_pct = non_negative(v, "--overshoot-weight"); }},
      {"--effort-weight", "S", [&](const std::string& v) { o.weights.effort_s = non_negative(v, "--effort-weight"); }},
      {"--quiet", nullptr, [&](const std::string&) { o.quiet = true; }},
  };
  parse_options("tune", args, specs, o.help);
  if (o.help) return o;
  if (!o.plan.empty() && !o.targets.empty())
    throw CliError("--plan and --targets exclude each other (the plan sets the targets)");
  if (!o.plan.empty() && o.duration_s > 0.0) throw CliError("--plan sets the duration; --duration is for targets");
  if (o.plan.empty() && o.preset.empty())
    throw CliError("tune needs --preset P; presets: " + join(control::preset_names()));
  return o;
}

EmulateOptions parse_emulate(const std::vector<std::string>& args) {
  EmulateOptions o;
  const std::vector<OptionSpec> specs = {
      {"--preset", "P",
       [&](const std::string& v) {
         check_preset(v);
         if (!control::find_preset(v)->plant.regulator.enabled)
           throw CliError("preset " + v + " has no chambers to drive; emulate fma-1 or fma-2");
         o.preset = v;
       }},
      {"--tracker", "ndi|igtl",
       [&](const std::string& v) {
         if (v != "ndi" && v != "igtl") throw CliError("--tracker must be ndi or igtl, not '" + v + "'");
         o.tracker = v;
       }},
      {"--modbus-port", "N",
       [&](const std::string& v) {
         const double port = parse_number(v, "--modbus-port");
         if (port < 0 || port > 65535 || port != std::floor(port))
           throw CliError("--modbus-port must be a port number (0 for any free one), not '" + v + "'");
         o.modbus_port = static_cast<int>(port);
       }},
      {"--write-config", "FILE", [&](const std::string& v) { o.config_out = v; }},
      {"--noise-mm", "S",
       [&](const std::string& v) {
         const double noise = parse_number(v, "--noise-mm");
         if (!(noise >= 0.0) || noise > 10.0) throw CliError("--noise-mm must be in [0, 10], not '" + v + "'");
         o.noise_mm = noise;
       }},
  };
  parse_options("emulate", args, specs, o.help);
  return o;
}

std::vector<control::Vec3> read_targets_csv(const std::string& file) {
  std::ifstream in(file);
  if (!in) throw CliError("--targets: cannot read '" + file + "'");
  std::vector<control::Vec3> targets;
  std::array<int, 3> column{-1, -1, -1};  // of x_m, y_m, z_m
  std::size_t columns = 0;
  std::string line;
  int number = 0;
  bool header = false;
  const auto split = [](const std::string& text) {
    std::vector<std::string> parts;
    std::size_t begin = 0;
    for (;;) {
      const std::size_t comma = text.find(',', begin);
      parts.emplace_back(
          trim(std::string_view(text).substr(begin, comma == std::string::npos ? std::string::npos : comma - begin)));
      if (comma == std::string::npos) return parts;
      begin = comma + 1;
    }
  };
  while (std::getline(in, line)) {
    ++number;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (trim(line).empty()) continue;
    const std::vector<std::string> cells = split(line);
    if (!header) {
      header = true;
      columns = cells.size();
      static constexpr const char* kNames[3] = {"x_m", "y_m", "z_m"};
      for (int k = 0; k < 3; ++k) {
        const auto it = std::find(cells.begin(), cells.end(), kNames[k]);
        if (it == cells.end())
          throw CliError("--targets: " + file + " line " + std::to_string(number) + ": the header has no column " +
                         kNames[k] + " (it needs x_m,y_m,z_m, in any order)");
        column[k] = static_cast<int>(it - cells.begin());
      }
      continue;
    }
    const std::string where = "--targets: " + file + " line " + std::to_string(number);
    if (cells.size() != columns)
      throw CliError(where + ": " + std::to_string(cells.size()) + " columns, the header has " +
                     std::to_string(columns));
    control::Vec3 t;
    for (int k = 0; k < 3; ++k) t[k] = parse_number(cells[static_cast<std::size_t>(column[k])], where);
    targets.push_back(t);
  }
  if (!header)
    throw CliError("--targets: " + file + " is empty (a header row naming x_m,y_m,z_m, then one target per line)");
  if (targets.empty()) throw CliError("--targets: " + file + " has no targets after its header");
  return targets;
}

std::vector<std::map<std::string, double>> parse_gain_sets(const std::string& text) {
  std::vector<std::map<std::string, double>> sets;
  std::size_t begin = 0;
  for (;;) {
    const std::size_t semicolon = text.find(';', begin);
    sets.push_back(
        parse_gains(text.substr(begin, semicolon == std::string::npos ? std::string::npos : semicolon - begin)));
    if (semicolon == std::string::npos) return sets;
    begin = semicolon + 1;
  }
}

namespace {

// "rbfnn:paper" -> the API's parse of {"estimator":"rbfnn","rbfnn":"paper"}: the names the API
// takes, and only those, whatever estimators it gains.
SweepEstimator parse_sweep_estimator(const std::string& text) {
  const std::size_t colon = text.find(':');
  Json request{{"estimator", text.substr(0, colon)}};
  if (colon != std::string::npos) request["rbfnn"] = text.substr(colon + 1);
  const Parsed<EstimatorRequest> parsed = parse_estimator_request(request);
  if (!parsed) {
    throw CliError("--estimators: '" + text + "': " + parsed.error().body["error"]["message"].get<std::string>() +
                   " (an RBFNN set follows a colon, e.g. rbfnn:paper)");
  }
  return SweepEstimator{text, parsed.value().estimator, parsed.value().rbfnn};
}

// theta -> theta1, phi -> phi1; empty for a name that is no joint variable.
std::string canonical_grid_axis(std::string_view name) {
  const std::string n = lower(trim(name));
  if (n == "theta") return "theta1";
  if (n == "phi") return "phi1";
  if (n == "theta1" || n == "phi1" || n == "theta2" || n == "phi2") return n;
  return {};
}

std::vector<GridAxis> parse_grid(const std::string& text) {
  std::vector<GridAxis> axes;
  std::size_t begin = 0;
  for (;;) {
    const std::size_t comma = text.find(',', begin);
    std::string_view item =
        trim(std::string_view(text).substr(begin, comma == std::string::npos ? std::string::npos : comma - begin));
    const std::size_t eq = item.find('=');
    if (eq != std::string_view::npos) {
      const std::string name = canonical_grid_axis(item.substr(0, eq));
      if (name.empty())
        throw CliError("--grid: unknown axis '" + std::string(item.substr(0, eq)) +
                       "'; axes: theta1 (or theta), phi1 (or phi), theta2");
      for (const GridAxis& a : axes)
        if (a.name == name) throw CliError("--grid: axis " + name + " given twice");
      axes.push_back(GridAxis{name, {}});
      item = trim(item.substr(eq + 1));
    } else if (axes.empty()) {
      throw CliError("--grid must start with an axis name, e.g. theta=0.3,0.6,phi=-0.4:0.4:3, not '" + text + "'");
    }
    const std::string what = "--grid: " + axes.back().name;
    if (item.empty()) throw CliError(what + ": empty value in '" + text + "'");
    if (item.find(':') != std::string_view::npos) {
      // A:B:N, N values from A to B, both ends exact.
      const std::size_t c1 = item.find(':');
      const std::size_t c2 = item.find(':', c1 + 1);
      if (c2 == std::string_view::npos || item.find(':', c2 + 1) != std::string_view::npos)
        throw CliError(what + ": a range is A:B:N (N values from A to B), not '" + std::string(item) + "'");
      const double a = parse_number(item.substr(0, c1), what);
      const double b = parse_number(item.substr(c1 + 1, c2 - c1 - 1), what);
      const double n = parse_number(item.substr(c2 + 1), what);
      if (n != std::floor(n) || n < 1 || n > 1000)
        throw CliError(what + ": N of A:B:N must be a whole number from 1 to 1000, not '" + std::string(item) + "'");
      const int count = static_cast<int>(n);
      if (count == 1 && a != b) throw CliError(what + ": A:B:1 needs A == B, got '" + std::string(item) + "'");
      for (int k = 0; k < count; ++k)
        axes.back().values_rad.push_back(k == count - 1 ? b : a + (b - a) * k / std::max(1, count - 1));
    } else {
      axes.back().values_rad.push_back(parse_number(item, what));
    }
    if (comma == std::string::npos) break;
    begin = comma + 1;
  }
  return axes;
}

int parse_count(const std::string& v, const std::string& what, int min, int max) {
  const double n = parse_number(v, what);
  if (n != std::floor(n) || n < min || n > max)
    throw CliError(what + " must be a whole number from " + std::to_string(min) + " to " + std::to_string(max) +
                   ", not '" + v + "'");
  return static_cast<int>(n);
}

}  // namespace

SweepOptions parse_sweep(const std::vector<std::string>& args) {
  SweepOptions o;
  o.args = args;
  bool shard_given = false;
  std::string grid_text;
  const std::vector<OptionSpec> specs = {
      {"--preset", "P",
       [&](const std::string& v) {
         check_preset(v);
         o.preset = v;
       }},
      {"--estimators", "E1,E2,...",
       [&](const std::string& v) {
         std::size_t begin = 0;
         for (;;) {
           const std::size_t comma = v.find(',', begin);
           const std::string item(
               trim(std::string_view(v).substr(begin, comma == std::string::npos ? std::string::npos : comma - begin)));
           if (item.empty()) throw CliError("--estimators: empty name in '" + v + "'");
           for (const SweepEstimator& e : o.estimators)
             if (e.label == item) throw CliError("--estimators: " + item + " given twice");
           o.estimators.push_back(parse_sweep_estimator(item));
           if (comma == std::string::npos) break;
           begin = comma + 1;
         }
       }},
      {"--targets", "FILE.csv", [&](const std::string& v) { o.targets = v; }},
      {"--grid", "AXIS=VALUES,...",
       [&](const std::string& v) {
         grid_text = v;
         o.grid = parse_grid(v);
       }},
      {"--gains", "kp=..,ki=..[;kp=..]", [&](const std::string& v) { o.gains = parse_gain_sets(v); }},
      {"--force", "T0,FX,FY,FZ[,DURATION]", [&](const std::string& v) { o.force = parse_force_spec(v); }},
      {"--duration", "S", [&](const std::string& v) { o.duration_s = parse_duration(v); }},
      {"--jobs", "N", [&](const std::string& v) { o.jobs = parse_count(v, "--jobs", 1, 1024); }},
      {"--out", "FILE.csv", [&](const std::string& v) { o.out = v; }},
      {"--plot", "DIR", [&](const std::string& v) { o.plot = v; }},
      {"--shard", "I/N",
       [&](const std::string& v) {
         const std::size_t slash = v.find('/');
         if (slash == std::string::npos) throw CliError("--shard takes I/N (0-based: 0/4 .. 3/4), not '" + v + "'");
         o.shard_count = parse_count(v.substr(slash + 1), "--shard: N", 1, 100000);
         o.shard_index = parse_count(v.substr(0, slash), "--shard: I", 0, 100000);
         if (o.shard_index >= o.shard_count)
           throw CliError("--shard: I is 0-based and below N (0/" + std::to_string(o.shard_count) + " .. " +
                          std::to_string(o.shard_count - 1) + "/" + std::to_string(o.shard_count) + "), not '" + v +
                          "'");
         shard_given = true;
       }},
      {"--emit-slurm", "FILE", [&](const std::string& v) { o.emit_slurm = v; }},
      {"--shards", "N", [&](const std::string& v) { o.shards = parse_count(v, "--shards", 1, 100000); }},
      {"--mapping", "decoupled|jacobian", [&](const std::string& v) { o.mapping = parse_mapping(v); }},
      {"--anti-windup", "on|off", [&](const std::string& v) { o.anti_windup = parse_on_off("--anti-windup", v); }},
      {"--shaping", "on|off", [&](const std::string& v) { o.shaping = parse_on_off("--shaping", v); }},
      {"--seed", "N", [&](const std::string& v) { o.seed = parse_seed(v); }},
      {"--quiet", nullptr, [&](const std::string&) { o.quiet = true; }},
  };
  parse_options("sweep", args, specs, o.help);
  if (o.help) return o;
  if (o.preset.empty()) throw CliError("sweep needs --preset P (" + join(control::preset_names()) + ")");
  if (o.estimators.empty()) throw CliError("sweep needs --estimators E1,E2,... (e.g. integral,rbfnn)");
  if (o.targets.empty() == o.grid.empty())
    throw CliError(o.targets.empty() ? "sweep needs --targets FILE.csv or --grid AXIS=VALUES,..."
                                     : "give --targets or --grid, not both");
  if (!o.grid.empty()) {
    // One axis per joint variable the preset regulates, each given.
    const control::Preset preset = *control::find_preset(o.preset);
    std::vector<std::string> wanted;
    for (int c = 0; c < preset.channel_count; ++c)
      wanted.push_back((preset.channels[c].variable == control::ObserverChannel::Variable::kTheta ? "theta" : "phi") +
                       std::to_string(preset.channels[c].fma + 1));
    for (const GridAxis& a : o.grid)
      if (std::find(wanted.begin(), wanted.end(), a.name) == wanted.end())
        throw CliError("--grid: " + o.preset + " does not regulate " + a.name + "; its axes: " + join(wanted));
    std::vector<std::string> missing;
    for (const std::string& w : wanted)
      if (std::none_of(o.grid.begin(), o.grid.end(), [&](const GridAxis& a) { return a.name == w; }))
        missing.push_back(w);
    if (!missing.empty())
      throw CliError("--grid: " + o.preset + " needs a value list for " + join(missing) +
                     " too (one value fixes it, e.g. " + missing[0] + "=0.5)");
  }
  if (!o.emit_slurm.empty() && o.shards == 0) throw CliError("--emit-slurm FILE needs --shards N (the array's size)");
  if (o.shards != 0 && o.emit_slurm.empty())
    throw CliError("--shards N goes with --emit-slurm FILE (one shard: --shard I/N)");
  if (!o.emit_slurm.empty() && shard_given) throw CliError("--emit-slurm writes every shard's command; drop --shard");
  if (!o.emit_slurm.empty() && o.out.empty()) throw CliError("--emit-slurm needs --out FILE.csv (the merged result)");
  return o;
}

SweepMergeOptions parse_sweep_merge(const std::vector<std::string>& args) {
  SweepMergeOptions o;
  std::vector<std::string> files;
  std::vector<std::string> options;
  for (std::size_t i = 0; i < args.size(); ++i) {
    if (args[i] == "--runs" && i + 1 < args.size()) {
      options.push_back(args[i]);
      options.push_back(args[++i]);
    } else if (args[i].compare(0, 2, "--") == 0 || args[i] == "-h") {
      options.push_back(args[i]);
    } else {
      files.push_back(args[i]);
    }
  }
  const std::vector<OptionSpec> specs = {
      {"--runs", "N",
       [&](const std::string& v) { o.runs = static_cast<std::size_t>(parse_count(v, "--runs", 1, 1000000000)); }},
  };
  parse_options("sweep-merge", options, specs, o.help);
  if (o.help) return o;
  if (files.size() < 2)
    throw CliError("sweep-merge needs OUT.csv and at least one shard CSV (sweep-merge OUT.csv IN1.csv IN2.csv ...)");
  o.out = files[0];
  o.inputs.assign(files.begin() + 1, files.end());
  for (const std::string& in : o.inputs)
    if (in == o.out) throw CliError("sweep-merge: the output " + o.out + " is also an input");
  return o;
}

std::string serve_usage() {
  return "usage: softarm serve [options]\n"
         "\n"
         "Runs the control loop on a plant and serves the dashboard, the HTTP API and the\n"
         "WebSocket stream (SPEC §5). Prints the dashboard URL with its access token.\n"
         "\n"
         "options:\n"
         "  --preset P            paper-sim | fma-1 | fma-2 (default: fma-2)\n"
         "  --plant sim|hardware  (default: sim; hardware needs --config)\n"
         "  --config FILE         hardware configuration (lab.json)\n"
         "  --listen HOST:PORT    (default: 127.0.0.1:8080; port 0 picks a free one)\n"
         "  --db FILE             trial log (default: softarm.db)\n"
         "  --token T             access token (default: a random one, printed)\n"
         "  --time-scale X        the simulated plant runs X times faster than the wall clock\n"
         "  --web-root DIR        dashboard files (default: web/ of the source tree)\n"
         "  --allow-host NAMES    accept these names (comma-separated) in the Host header too;\n"
         "                        loopback names and the listen address always are (DNS rebinding)\n"
         "  --min-free-mb MB      free space the database's disk must keep: trials are refused\n"
         "                        below it and a running one ends as 'failed' (default: 64)\n"
         "  --shaping on|off      reference shaping: a rate- and acceleration-limited reference\n"
         "                        between the target and the estimators (default: the preset's,\n"
         "                        off for paper-sim, on for fma-1 and fma-2)\n"
         "  -h, --help            this text\n";
}

std::string figure_usage() {
  std::ostringstream s;
  s << "usage: softarm figure --db FILE --trials ID[,ID...] --out FILE.png [options]\n"
       "\n"
       "Draws trials stored in a database (by softarm simulate --db or softarm serve) as one PNG:\n"
       "one trial alone, or up to "
    << kMaxComparedTrials
    << " overlaid on the same axes, one colour per trial, every legend entry\n"
       "naming its trial (the trial's name, e.g. simulate --name). The same figure as\n"
       "GET /api/trials/{id}/plot.png (?compare=ID for two).\n"
       "\n"
       "options:\n"
       "  --db FILE             the database (must exist)\n"
       "  --trials ID[,ID...]   trial ids, 1 to "
    << kMaxComparedTrials
    << ", in legend order\n"
       "  --out FILE.png        the figure written\n"
       "  --title T             figure title (default: the trial's name, or \"trials A, B and C\")\n"
       "  --width W             pixels, "
    << kMinPlotSize_px << ".." << kMaxPlotSize_px << " (default: " << kDefaultPlotWidth_px
    << ")\n"
       "  --height H            pixels, "
    << kMinPlotSize_px << ".." << kMaxPlotSize_px << " (default: " << kDefaultPlotHeight_px
    << ")\n"
       "  --signals LIST        panels, comma-separated: tip, u, pressure, theta, delta\n"
       "                        (default: tip,u)\n"
       "  -h, --help            this text\n"
       "\n"
       "Exit status: 0 written, 1 an error while drawing or writing, 2 a bad command line, a\n"
       "missing database, an unknown trial or one without samples.\n"
       "\n"
       "example (what scripts/figures.sh does for docs/paper-fig3.png):\n"
       "  softarm simulate --preset paper-sim --target 0.5 --duration 150 --force 75,0.01,0,0 \\\n"
       "      --db figs.db --name integral --quiet\n"
       "  softarm simulate ... --estimator rbfnn --db figs.db --name rbfnn --quiet\n"
       "  softarm figure --db figs.db --trials 1,2 --out paper-fig3.png --title paper-fig3\n";
  return s.str();
}

std::string export_usage() {
  return "usage: softarm export --db FILE --trial ID (--mcap OUT.mcap | --csv OUT.csv | --json OUT.json)...\n"
         "\n"
         "Writes one stored trial (of softarm serve or simulate --db) to files: the same bytes as the\n"
         "REST downloads GET /api/trials/ID/trial.mcap, samples.csv and samples.json (README\n"
         "\"Foxglove and MCAP\"). The database may be in use by a running server.\n"
         "\n"
         "options:\n"
         "  --db FILE             the database (must exist)\n"
         "  --trial ID            the trial\n"
         "  --mcap OUT.mcap       the trial as MCAP: zstd chunks, indexed, on the Foxglove channels\n"
         "  --csv OUT.csv         its samples as CSV\n"
         "  --json OUT.json       its record and samples as JSON\n"
         "  --quiet               no progress on stderr (shown for exports over a second)\n"
         "\n"
         "example:\n"
         "  softarm export --db softarm.db --trial 3 --mcap trial-3.mcap\n";
}

std::string sweep_usage() {
  std::ostringstream s;
  s << "usage: softarm sweep --preset P --estimators E1,E2,... (--targets FILE.csv | --grid SPEC)\n"
       "                     [options]\n"
       "\n"
       "Runs one closed loop per (target, estimator, gains set) on the simulated plant, in-process\n"
       "on worker threads (each run with its own plant), and scores each from the true tip:\n"
       "reached within 1 mm, settle time, overshoot along the step, final error (mean over the\n"
       "last second), IAE, effort. Progress on stderr; one JSON line of summary on stdout.\n"
       "\n"
       "options:\n"
       "  --preset P            "
    << join(control::preset_names(), " | ")
    << "\n"
       "  --estimators LIST     comma-separated estimator names as the API takes them, an RBFNN\n"
       "                        parameter set after a colon: integral,rbfnn,rbfnn:paper,\n"
       "                        rbfnn-residual, rbfnn-joint\n"
       "  --targets FILE.csv    a header naming x_m,y_m,z_m (any order, other columns ignored),\n"
       "                        then one target per line\n"
       "  --grid SPEC           model tips over joint variables: AXIS=VALUES per variable the\n"
       "                        preset regulates (theta1 or theta, phi1 or phi, theta2), VALUES a\n"
       "                        comma list or A:B:N (N values from A to B), e.g.\n"
       "                        fma-1: theta=0.3,0.6,0.9,1.2,1.35,phi=-1.2:1.2:7\n"
       "                        fma-2: theta1=0.2:1.1:4,theta2=0.2:1.1:4,phi1=0.5\n"
       "  --gains SETS          gain sets separated by ';', each as simulate's --gains, e.g.\n"
       "                        \"kp=0.2,ki=10;kp=0.3\" (default: the preset's gains)\n"
       "  --force T0,FX,FY,FZ[,DURATION]\n"
       "                        the same force in every run, as simulate's --force\n"
       "  --duration S          simulated seconds per run (default: "
    << kDefaultSweepDuration_s
    << ")\n"
       "  --mapping M           decoupled | jacobian (default: the preset's)\n"
       "  --anti-windup on|off  as simulate's (default: the preset's)\n"
       "  --shaping on|off      reference shaping, as simulate's (default: the preset's)\n"
       "  --seed N              seed of the tracker noise (the same in every run)\n"
       "  --jobs N              worker threads (default: all cores)\n"
       "  --out FILE.csv        one row per run (README \"Sweeps\" lists the columns)\n"
       "  --plot DIR            a settle-time heatmap PNG per estimator (and gains set) and\n"
       "                        summary.json\n"
       "  --shard I/N           run only the runs whose index % N == I (0-based I); join the\n"
       "                        shards' CSVs with softarm sweep-merge\n"
       "  --emit-slurm FILE     write a script that submits the sweep as a Slurm array of\n"
       "  --shards N            N shards and a merge job after them, and exit (needs --out)\n"
       "  --quiet               no progress on stderr\n"
       "  -h, --help            this text\n"
       "\n"
       "Exit status: 0 every run finished (a miss is a result, not an error), 1 an error while\n"
       "running or writing, 2 a bad command line.\n"
       "\n"
       "example (README \"Workspace maps\"):\n"
       "  softarm sweep --preset fma-1 --estimators integral \\\n"
       "      --grid theta=0.3,0.6,0.9,1.2,1.35,phi=-1.2:1.2:7 --out fma1.csv --plot fma1-plots\n";
  return s.str();
}

std::string sweep_merge_usage() {
  return "usage: softarm sweep-merge OUT.csv IN1.csv IN2.csv ... [--runs N]\n"
         "\n"
         "Joins the CSVs of softarm sweep --shard I/N runs into OUT.csv, rows in run-index order:\n"
         "the same file one unsharded sweep writes. Refuses files whose headers differ, a run\n"
         "index in two files, and missing indexes (gaps; with --runs N, also any index from 0 to\n"
         "N-1 not present, and any beyond).\n"
         "\n"
         "options:\n"
         "  --runs N              the whole sweep's run count (sweep prints it as \"runs_total\")\n"
         "  -h, --help            this text\n";
}

std::string tune_usage() {
  std::ostringstream s;
  const TuneWeights w;
  s << "usage: softarm tune --preset P [options]\n"
       "\n"
       "Searches kp, km, kv, alpha and kI for the lowest cost over a scenario, evaluating only gains\n"
       "for which the gating conditions (23a) and (23b) hold (the report of check-gains). Runs on\n"
       "the simulated plant on all cores, with a progress bar on stderr; prints the tuned gains,\n"
       "their stability report and a before/after table (preset gains vs tuned) on stdout.\n"
       "\n"
       "Cost per run (s): settle time to 1 mm (a miss: the run's duration + --miss-penalty)\n"
       "+ --overshoot-weight x overshoot % + --effort-weight x effort / the preset gains' effort;\n"
       "a gain set's cost is the mean over the scenario.\n"
       "\n"
       "options:\n"
       "  --preset P            "
    << join(control::preset_names(), " | ")
    << " (a --plan names its own)\n"
       "  --estimator E         integral | rbfnn | rbfnn-residual | rbfnn-joint (default: integral)\n"
       "  --targets FILE.csv    targets, header x_m,y_m,z_m (default: 2 or 3 model tips of the preset)\n"
       "  --plan FILE.json      a trial plan as the scenario instead (as simulate --plan)\n"
       "  --duration S          simulated seconds per run (default: 30 paper-sim, 12 fma-1, 20 fma-2)\n"
       "  --jobs N              worker threads (default: all cores)\n"
       "  --budget RUNS         closed-loop runs in all, the preset gains' included (default: "
    << kDefaultTuneBudgetRuns
    << ")\n"
       "  --seed N              seed of the search's Latin-hypercube sample (default: 1)\n"
       "  --miss-penalty S      (default: "
    << w.miss_penalty_s
    << ")\n"
       "  --overshoot-weight S  seconds per % of overshoot (default: "
    << w.overshoot_s_per_pct
    << ")\n"
       "  --effort-weight S     seconds per unit of effort relative to the preset gains' (default: "
    << w.effort_s
    << ")\n"
       "  --out DIR             also write DIR/tune.json and DIR/tune.png (true tip vs target,\n"
       "                        preset gains and tuned gains overlaid)\n"
       "  --quiet               no progress bar\n"
       "  -h, --help            this text\n"
       "\n"
       "Exit status: 0 done, 1 no certified gains ran without a fault, 2 a bad command line.\n"
       "\n"
       "example:\n"
       "  softarm tune --preset fma-1 --budget 120 --out tune-fma1\n";
  return s.str();
}

std::string usage() {
  std::ostringstream s;
  s << "usage: softarm <command> [options]\n"
       "\n"
       "Position control of a pneumatic soft manipulator (Franco et al. 2020).\n"
       "\n"
       "commands:\n"
       "  simulate      run one trial on the simulated plant, headless and as fast as possible;\n"
       "                prints one JSON line of metrics\n"
       "  check-gains   print the stability report (20)/(23) of a preset's gains as JSON;\n"
       "                exit status 1 if they fail it\n"
       "  serve         run the control loop and serve the dashboard and the HTTP API\n"
       "  emulate       the lab's tracker and pressure outputs, emulated on the simulated plant\n"
       "  figure        draw trials stored by simulate --db or serve, overlaid, as one PNG\n"
       "  export        write a stored trial as MCAP (for Foxglove), CSV or JSON\n"
       "  sweep         many closed-loop runs (targets x estimators x gains) on all cores, one\n"
       "                CSV row each, heatmaps and a summary\n"
       "  sweep-merge   join the CSVs of sweep --shard runs, in run order\n"
       "  tune          search certified gains (23a)/(23b) for the lowest settle/overshoot/effort cost\n"
       "  help [CMD]    this text, or the options of CMD\n"
       "  --version     print the version\n"
       "\n"
       "presets: "
    << join(control::preset_names())
    << "\n"
       "Run `softarm <command> --help` for a command's options.\n";
  return s.str();
}

std::string simulate_usage() {
  std::ostringstream s;
  s << "usage: softarm simulate [options]\n"
       "\n"
       "Runs one closed-loop trial on the simulated plant as fast as the CPU allows and prints\n"
       "its metrics as one JSON line on stdout (progress goes to stderr).\n"
       "\n"
       "options:\n"
       "  --preset P            "
    << join(control::preset_names(), " | ")
    << " (default: paper-sim)\n"
       "  --estimator E         integral | rbfnn | rbfnn-residual | rbfnn-joint (default: integral)\n"
       "  --rbfnn SET           RBFNN parameters: paper (as printed in the paper) | default\n"
       "                        (ours, normalised inputs; default)\n"
       "  --target X[,Y,Z]      tip target in metres; X alone keeps y and z of the rest pose\n"
       "                        (default: the rest pose)\n"
       "  --gains LIST          override gains, e.g. kp=0.2,km=10,kv=10,alpha=1,ki=5 (kI works too)\n"
       "  --path sine,AXIS,AMPLITUDE_M,PERIOD_S\n"
       "                        moving target: AXIS x|y|z, centre + AMPLITUDE_M sin(2 pi t /\n"
       "                        PERIOD_S), centred on --target (else the rest pose)\n"
       "  --path circle,PLANE,RADIUS_M,PERIOD_S\n"
       "                        PLANE xy|xz|yz, RADIUS_M about --target (else the rest pose),\n"
       "                        one turn per PERIOD_S, starting on the plane's first axis\n"
       "  --path waypoints,FILE.csv[,linear|min-jerk]\n"
       "                        CSV with a header row, then t_s,x_m,y_m,z_m per line; linear\n"
       "                        (default) or minimum-jerk between them. A path is checked\n"
       "                        point by point against the workspace before the run; the\n"
       "                        metrics gain \"tracking\" (RMS, max error and lag per axis)\n"
       "  --duration S          simulated seconds, 0 < S <= 1e6 (default: "
    << kDefaultSimulateDuration_s
    << ")\n"
       "  --force T0,FX,FY,FZ[,DURATION]\n"
       "                        force in newtons on the tip from T0 s, for DURATION s\n"
       "                        (default: to the end), e.g. 75,0.01,0,0 for the paper's Fig. 3\n"
       "  --out FILE            write every sample as CSV (SPEC columns)\n"
       "  --db FILE             also store the run as a trial in this database (as serve does)\n"
       "  --mcap FILE           also write the run as MCAP (README \"Foxglove and MCAP\"), as it runs\n"
       "  --name NAME           the --db trial's name, shown in its legend by softarm figure\n"
       "                        (default: \"simulate PRESET ESTIMATOR\")\n"
       "  --plot FILE           write a PNG figure of the run: tip vs target per regulated\n"
       "                        coordinate and u, 1200x800 (as GET /api/trials/{id}/plot.png)\n"
       "  --seed N              seed of the tracker noise (presets with noisy sensing)\n"
       "  --mapping M           decoupled (the paper's) | jacobian (default: the preset's)\n"
       "  --plan FILE           run a trial plan (JSON: preset, duration_s, steps with t_s and\n"
       "                        target_m, estimator, rbfnn, path, force_n, force_duration_s,\n"
       "                        gains, force); checked completely first, every problem on\n"
       "                        stderr (exit 2). Not with --preset, --target, --duration,\n"
       "                        --force; --estimator replaces the estimator of a step at 0 s,\n"
       "                        --gains are the gains the plan's \"gains\" merge into\n"
       "  --anti-windup on|off  on: the estimates are clamped to the joint limits and the\n"
       "                        integral observer freezes while the actuator saturates (ours);\n"
       "                        off: (12) and the RBFNN as the paper writes them\n"
       "                        (default: off for paper-sim, on for fma-1 and fma-2)\n"
       "  --shaping on|off      on: the estimators regulate to a rate- and acceleration-limited\n"
       "                        reference that moves to the target (ours, so a step does not\n"
       "                        whip the arm); off: to the target itself, as the paper\n"
       "                        (default: off for paper-sim, on for fma-1 and fma-2)\n"
       "  --quiet               no progress on stderr\n"
       "  -h, --help            this text\n"
       "\n"
       "example (the paper's Fig. 3):\n"
       "  softarm simulate --preset paper-sim --estimator integral --target 0.5 --duration 150 \\\n"
       "      --force 75,0.01,0,0 --out paper-fig3.csv\n";
  return s.str();
}

std::string check_gains_usage() {
  std::ostringstream s;
  s << "usage: softarm check-gains [--preset P] [--gains LIST]\n"
       "\n"
       "Prints the stability report of the conditions (20)/(23) for the preset's gains (with the\n"
       "overrides of --gains) as JSON on stdout and as a table on stderr. Exit status: 0 if all\n"
       "conditions hold, 1 if not, 2 for a bad command line.\n"
       "\n"
       "options:\n"
       "  --preset P            "
    << join(control::preset_names(), " | ")
    << " (default: paper-sim)\n"
       "  --gains LIST          e.g. kp=0.2,km=10,kv=10,alpha=1,ki=5 (kI works too)\n"
       "  -h, --help            this text\n";
  return s.str();
}

}  // namespace softarm::server
