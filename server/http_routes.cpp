#include "server/http_routes.hpp"

namespace softarm::server {
namespace {

using namespace methods;
namespace http = boost::beast::http;

// SPEC §5. POST /api/estop runs on the network strand: it must never wait behind a pool, a lock
// or the database, and it is never a control request (anyone with the token may stop the arm).
constexpr RouteSpec kRoutes[] = {
    {"/api/health", Route::kHealth, kGet, Access::kPublic, kNone, kNone, Lane::kWork},
    {"/metrics", Route::kMetrics, kGet, Access::kToken, kNone, kNone, Lane::kWork},
    {"/api/state", Route::kState, kGet, Access::kToken, kNone, kNone, Lane::kWork},
    {"/api/config", Route::kConfig, kGet, Access::kToken, kNone, kNone, Lane::kWork},
    {"/api/gains", Route::kGains, kPut, Access::kToken, kPut, kPut, Lane::kWork},
    {"/api/stability", Route::kStability, kGet, Access::kToken, kNone, kNone, Lane::kWork},
    {"/api/workspace", Route::kWorkspace, kGet, Access::kToken, kNone, kNone, Lane::kWork},
    {"/api/estimator", Route::kEstimator, kPut, Access::kToken, kPut, kPut, Lane::kWork},
    {"/api/target", Route::kTarget, kPost, Access::kToken, kPost, kPost, Lane::kWork},
    {"/api/trials", Route::kTrials, kGet | kPost, Access::kToken, kPost, kPost, Lane::kWork},
    {"/api/trials/{id}", Route::kTrial, kGet | kDelete, Access::kToken, kNone, kNone, Lane::kWork},
    {"/api/trials/{id}/stop", Route::kTrialStop, kPost, Access::kToken, kPost, kNone, Lane::kWork},
    {"/api/trials/{id}/samples.csv", Route::kSamplesCsv, kGet, Access::kToken, kNone, kNone, Lane::kExport},
    {"/api/trials/{id}/samples.json", Route::kSamplesJson, kGet, Access::kToken, kNone, kNone, Lane::kExport},
    {"/api/trials/{id}/trial.mcap", Route::kTrialMcap, kGet, Access::kToken, kNone, kNone, Lane::kExport},
    {"/api/trials/{id}/plot.png", Route::kPlot, kGet, Access::kToken, kNone, kNone, Lane::kWork},
    {"/api/disturbance", Route::kDisturbance, kPost, Access::kToken, kPost, kPost, Lane::kWork},
    {"/api/estop", Route::kEstop, kPost, Access::kToken, kNone, kNone, Lane::kNetwork},
    {"/api/estop/reset", Route::kEstopReset, kPost, Access::kToken, kPost, kNone, Lane::kWork},
    {"/api/tune", Route::kTune, kGet | kPost | kDelete, Access::kToken, kPost | kDelete, kPost, Lane::kWork},
};

constexpr std::string_view kIdSegment = "/{id}";
constexpr std::size_t kMaxIdDigits = 18;  // fits std::int64_t

// Matches path against pattern segment by segment; {id} takes the digits into id.
bool matches(std::string_view pattern, std::string_view path, std::int64_t& id) {
  while (true) {
    const std::size_t p_slash = pattern.find('/', 1);
    const std::size_t s_slash = path.find('/', 1);
    const std::string_view p_segment = pattern.substr(0, p_slash);
    const std::string_view s_segment = path.substr(0, s_slash);
    if (p_segment == kIdSegment) {
      const std::string_view digits = s_segment.substr(s_segment.empty() ? 0 : 1);
      if (!s_segment.starts_with('/') || digits.empty() || digits.size() > kMaxIdDigits) return false;
      std::int64_t value = 0;
      for (const char c : digits) {
        if (c < '0' || c > '9') return false;
        value = value * 10 + (c - '0');
      }
      id = value;
    } else if (p_segment != s_segment) {
      return false;
    }
    if (p_slash == std::string_view::npos || s_slash == std::string_view::npos)
      return p_slash == std::string_view::npos && s_slash == std::string_view::npos;
    pattern = pattern.substr(p_slash);
    path = path.substr(s_slash);
  }
}

}  // namespace

std::optional<RouteMatch> match_route(std::string_view path) {
  for (const RouteSpec& spec : kRoutes) {
    std::int64_t id = 0;
    if (matches(spec.path, path, id)) return RouteMatch{&spec, id};
  }
  return std::nullopt;
}

unsigned method_bit(http::verb method) {
  switch (method) {
    case http::verb::get: return kGet;
    case http::verb::post: return kPost;
    case http::verb::put: return kPut;
    case http::verb::delete_: return kDelete;
    default: return kNone;
  }
}

std::string allow_header(unsigned set) {
  std::string out;
  for (const auto& [bit, name] : {std::pair{kGet, "GET"}, {kPost, "POST"}, {kPut, "PUT"}, {kDelete, "DELETE"}}) {
    if ((set & bit) == 0) continue;
    if (!out.empty()) out += ", ";
    out += name;
  }
  return out;
}

}  // namespace softarm::server
