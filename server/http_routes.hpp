// The route table of the HTTP API (SPEC §5): one row per path with its methods, access, the
// methods that need the control lease, the methods that carry a JSON body, and the lane its Api
// call runs on. The HTTP session (server/http_session.cpp) looks requests up here and does what
// the row says; /ws and the static files are outside the table.
#pragma once

#include <ostream>  // before Beast's verb.hpp, which needs it

#include <boost/beast/http/verb.hpp>

#include <cstdint>
#include <optional>
#include <string>
#include <string_view>

namespace softarm::server {

enum class Route {
  kHealth,
  kMetrics,
  kState,
  kConfig,
  kGains,
  kStability,
  kWorkspace,
  kEstimator,
  kTarget,
  kTrials,
  kTrial,
  kTrialStop,
  kSamplesCsv,
  kSamplesJson,
  kTrialMcap,
  kPlot,
  kDisturbance,
  kEstop,
  kEstopReset,
  kTune,
};

// Method sets as bit masks.
namespace methods {
inline constexpr unsigned kNone = 0;
inline constexpr unsigned kGet = 1u << 0;
inline constexpr unsigned kPost = 1u << 1;
inline constexpr unsigned kPut = 1u << 2;
inline constexpr unsigned kDelete = 1u << 3;
}  // namespace methods

enum class Access {
  kPublic,  // no token (GET /api/health)
  kToken,   // Authorization: Bearer or the cookie
};

// Where the Api call runs.
enum class Lane {
  kNetwork,  // at once on the connection's network strand: lock-free Api calls only (e-stop)
  kWork,     // the work pool (reply posted back to the strand)
  kExport,   // an export thread, streaming
};

struct RouteSpec {
  std::string_view path;  // "{id}" stands for a trial id: 1 to 18 digits
  Route route;
  unsigned methods;  // allowed; others: 405
  Access access;
  unsigned control;  // methods only the lease holder may use (409 lease_held for others)
  unsigned body;     // methods whose request carries a JSON body
  Lane lane;
};

struct RouteMatch {
  const RouteSpec* spec = nullptr;
  std::int64_t id = 0;  // for paths with {id}
};

// The row for path, or nullopt (404).
std::optional<RouteMatch> match_route(std::string_view path);

unsigned method_bit(boost::beast::http::verb method);
inline bool has(unsigned set, boost::beast::http::verb method) { return (set & method_bit(method)) != 0; }
// "GET, POST": the Allow header of a 405.
std::string allow_header(unsigned methods);

}  // namespace softarm::server
