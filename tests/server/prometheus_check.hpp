// A checker of Prometheus text (exposition format 0.0.4) for the tests of /metrics: every sample
// belongs to a family announced by HELP and TYPE lines before it, a family comes once, values
// are numbers. Returns "" or the first problem.
#pragma once

#include <cstdlib>
#include <set>
#include <sstream>
#include <string>

namespace softarm::server {

inline std::string prometheus_problems(const std::string& text) {
  std::istringstream in(text);
  std::string line;
  std::set<std::string> families;
  std::string current, type;
  int n = 0;
  while (std::getline(in, line)) {
    ++n;
    const std::string where = "line " + std::to_string(n) + " '" + line + "': ";
    if (line.rfind("# HELP ", 0) == 0) {
      const std::string name = line.substr(7, line.find(' ', 7) - 7);
      if (!families.insert(name).second) return where + "family " + name + " twice";
      current = name;
      type.clear();
      continue;
    }
    if (line.rfind("# TYPE ", 0) == 0) {
      const std::string name = line.substr(7, line.find(' ', 7) - 7);
      if (name != current) return where + "TYPE without its HELP";
      type = line.substr(7 + name.size() + 1);
      if (type != "counter" && type != "gauge" && type != "histogram") return where + "unknown type";
      continue;
    }
    if (line.empty() || line[0] == '#') return where + "stray line";
    const std::size_t name_end = line.find_first_of("{ ");
    const std::string name = line.substr(0, name_end);
    const bool histogram_part =
        type == "histogram" && (name == current + "_bucket" || name == current + "_sum" || name == current + "_count");
    if (type.empty() || (name != current && !histogram_part)) return where + "sample outside its family";
    const std::string value = line.substr(line.rfind(' ') + 1);
    if (value != "NaN" && value != "+Inf" && value != "-Inf") {
      char* end = nullptr;
      std::strtod(value.c_str(), &end);
      if (value.empty() || *end != '\0') return where + "value is not a number";
    }
  }
  return {};
}

}  // namespace softarm::server
