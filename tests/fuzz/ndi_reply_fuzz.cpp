// NDI Combined API replies (hardware/ndi_protocol.hpp), as the tracker driver reads them: one
// line through check_reply (CRC, garbage in front, ERRORxx), its payload through parse_tx and
// parse_phsr; the same bytes also straight into parse_tx / parse_phsr (so the parsers are
// reached without a matching CRC) and into parse_command (the emulator's side of the line).
// Beyond memory and UB: a checked payload lies inside the line and its CRC matches; a parsed TX
// or PHSR reply holds at most kMaxHandles records, finite values and a near-unit quaternion,
// and formats back into a payload that parses to the same records.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

#include "hardware/ndi_protocol.hpp"
#include "tests/fuzz/fuzz_check.hpp"

namespace {

namespace ndi = softarm::hardware::ndi;

void check_tx(std::string_view payload) {
  ndi::TxReply tx;
  if (ndi::parse_tx(payload, tx) != ndi::ParseError::kNone) return;
  FUZZ_CHECK(tx.count >= 0 && tx.count <= ndi::kMaxHandles);
  for (int i = 0; i < tx.count; ++i) {
    const ndi::TxRecord& r = tx.records[static_cast<std::size_t>(i)];
    if (r.state != ndi::HandleState::kValid) continue;
    double norm2 = 0.0;
    for (const double q : r.q) norm2 += q * q;
    FUZZ_CHECK(std::isfinite(norm2) && norm2 >= 0.81 && norm2 <= 1.21);
    for (const double p : r.position_mm) FUZZ_CHECK(std::isfinite(p));
    FUZZ_CHECK(std::isfinite(r.rms_mm));
  }
  ndi::TxReply again;
  FUZZ_CHECK(ndi::parse_tx(ndi::format_tx(tx), again) == ndi::ParseError::kNone);
  FUZZ_CHECK(again.count == tx.count && again.system_status == tx.system_status);
  for (int i = 0; i < tx.count; ++i) {
    const auto k = static_cast<std::size_t>(i);
    FUZZ_CHECK(again.records[k].handle == tx.records[k].handle && again.records[k].state == tx.records[k].state);
    FUZZ_CHECK(again.records[k].port_status == tx.records[k].port_status &&
               again.records[k].frame == tx.records[k].frame);
  }
}

void check_phsr(std::string_view payload) {
  ndi::PortHandleList list;
  if (ndi::parse_phsr(payload, list) != ndi::ParseError::kNone) return;
  FUZZ_CHECK(list.count >= 0 && list.count <= ndi::kMaxHandles);
  ndi::PortHandleList again;
  FUZZ_CHECK(ndi::parse_phsr(ndi::format_phsr(list), again) == ndi::ParseError::kNone);
  FUZZ_CHECK(again.count == list.count);
  for (int i = 0; i < list.count; ++i) {
    const auto k = static_cast<std::size_t>(i);
    FUZZ_CHECK(again.entries[k].handle == list.entries[k].handle && again.entries[k].status == list.entries[k].status);
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view line(reinterpret_cast<const char*>(data), size);

  ndi::Reply reply;
  const ndi::ParseError checked = ndi::check_reply(line, reply);
  FUZZ_CHECK(ndi::to_string(checked) != nullptr);
  if (checked == ndi::ParseError::kNone) {
    // A view into the line, after the skipped bytes, followed by the 4 CRC digits.
    FUZZ_CHECK(reply.payload.data() == line.data() + reply.skipped_bytes);
    FUZZ_CHECK(reply.skipped_bytes + reply.payload.size() + 4 <= line.size());
    std::uint32_t crc = 0;
    FUZZ_CHECK(ndi::parse_hex(line.substr(reply.skipped_bytes + reply.payload.size(), 4), crc));
    FUZZ_CHECK(crc == ndi::crc16(reply.payload));
    FUZZ_CHECK(!ndi::has_unprintable(reply.payload));
    if (reply.is_error) {
      FUZZ_CHECK(reply.payload.substr(0, 5) == "ERROR");
      FUZZ_CHECK(ndi::describe(reply.error) != nullptr);
    } else {
      check_tx(reply.payload);
      check_phsr(reply.payload);
    }
  }
  check_tx(line);
  check_phsr(line);

  ndi::Command command;
  if (ndi::parse_command(line, command) == ndi::ParseError::kNone) {
    FUZZ_CHECK(!command.name.empty());
    FUZZ_CHECK(command.name.data() >= line.data() &&
               command.name.data() + command.name.size() <= line.data() + line.size());
    FUZZ_CHECK(command.params.empty() || (command.params.data() >= line.data() &&
                                          command.params.data() + command.params.size() <= line.data() + line.size()));
  }
  return 0;
}
