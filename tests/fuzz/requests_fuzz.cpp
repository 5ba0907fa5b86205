// HTTP request bodies into the typed requests (server/requests.hpp): any bytes through
// parse_json, then the JSON through every body parser. Beyond memory and UB: every error is a
// 400 or 422 whose body the server can send (dump() as the HTTP layer does it), and every
// request that parses holds the limits the header states.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "server/requests.hpp"
#include "tests/fuzz/fuzz_check.hpp"

namespace {

using namespace softarm::server;

void check_error(const ApiResult& error) {
  FUZZ_CHECK(error.status == 400 || error.status == 422);
  FUZZ_CHECK(error.body.contains("error"));
  // The transport's dump: invalid UTF-8 is replaced, never thrown.
  const std::string text = error.body.dump(-1, ' ', false, Json::error_handler_t::replace);
  FUZZ_CHECK(!text.empty());
}

template <class T, class Check>
void check(const Parsed<T>& parsed, Check&& holds) {
  if (parsed) {
    holds(parsed.value());
  } else {
    check_error(parsed.error());
  }
}

bool finite(const softarm::control::Vec3& v) { return v.allFinite(); }

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  const Parsed<Json> json = parse_json(text);
  if (!json) {
    check_error(json.error());
    return 0;
  }
  const Json& body = json.value();
  check(parse_gains_request(body), [](const GainsRequest& r) {
    FUZZ_CHECK(!r.gains.empty());
    for (const auto& [name, value] : r.gains) {
      FUZZ_CHECK(gain_name(name).has_value());
      FUZZ_CHECK(std::isfinite(value) && value > 0.0);
    }
  });
  check(parse_estimator_request(body),
        [](const EstimatorRequest& r) { FUZZ_CHECK(!r.rbfnn || *r.rbfnn == "paper" || *r.rbfnn == "default"); });
  check(parse_target_request(body), [](const TargetRequest& r) { FUZZ_CHECK(finite(r.target_m)); });
  check(parse_trial_request(body), [](const TrialRequest& r) {
    FUZZ_CHECK(!r.name.empty() && r.name.size() <= 4 * kMaxTrialNameChars);
    FUZZ_CHECK(!r.target_m || finite(*r.target_m));
    FUZZ_CHECK(!r.duration_s || (*r.duration_s > 0.0 && *r.duration_s <= kMaxTrialDurationS));
  });
  check(parse_disturbance_request(body), [](const DisturbanceRequest& r) {
    FUZZ_CHECK(finite(r.force_n) && r.force_n.norm() <= kMaxDisturbanceForceN);
    FUZZ_CHECK(r.duration_s > 0.0 && r.duration_s <= kMaxDisturbanceDurationS);
  });
  check(parse_tune_request(body), [](const TuneRequest& r) {
    FUZZ_CHECK(r.targets_m.size() <= kMaxTuneTargets);
    for (const auto& t : r.targets_m) FUZZ_CHECK(finite(t));
    FUZZ_CHECK(!(r.plan && !r.targets_m.empty()));
    FUZZ_CHECK(!r.budget_runs || (*r.budget_runs >= 1 && *r.budget_runs <= kMaxApiTuneBudget));
    FUZZ_CHECK(!r.duration_s || (*r.duration_s > 0.0 && *r.duration_s <= kMaxTuneDurationS));
  });
  return 0;
}
