// WebSocket client messages (server/requests.hpp): any bytes through parse_json and
// parse_client_message, as the WebSocket session takes a text frame. Beyond memory and UB:
// errors are 400/422 with a sendable body, the echoed id is null, a number or a string of at
// most kMaxMessageIdChars, and a parsed target is finite.
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "server/requests.hpp"
#include "tests/fuzz/fuzz_check.hpp"

namespace {

using namespace softarm::server;

void check_error(const ApiResult& error) {
  FUZZ_CHECK(error.status == 400 || error.status == 422);
  const std::string text = error.body.dump(-1, ' ', false, Json::error_handler_t::replace);
  FUZZ_CHECK(!text.empty());
}

void check_id(const Json& id) {
  FUZZ_CHECK(id.is_null() || id.is_number() ||
             (id.is_string() && id.get_ref<const std::string&>().size() <= 4 * kMaxMessageIdChars));
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  const Parsed<Json> json = parse_json(text);
  if (!json) {
    check_error(json.error());
    return 0;
  }
  check_id(client_message_id(json.value()));
  const Parsed<ClientMessage> message = parse_client_message(json.value());
  if (!message) {
    check_error(message.error());
    return 0;
  }
  const ClientMessage& m = message.value();
  check_id(m.id);
  FUZZ_CHECK(to_string(m.type) != nullptr);
  if (m.type == ClientMessageType::kTarget) FUZZ_CHECK(m.target.target_m.allFinite());
  if (m.type == ClientMessageType::kEstimator) {
    FUZZ_CHECK(!m.estimator.rbfnn || *m.estimator.rbfnn == "paper" || *m.estimator.rbfnn == "default");
  }
  return 0;
}
