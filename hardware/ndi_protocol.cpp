#include "hardware/ndi_protocol.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>

namespace softarm::hardware::ndi {
namespace {

bool hex_value(char c, unsigned& v) noexcept {
  if (c >= '0' && c <= '9') {
    v = static_cast<unsigned>(c - '0');
  } else if (c >= 'A' && c <= 'F') {
    v = static_cast<unsigned>(c - 'A' + 10);
  } else if (c >= 'a' && c <= 'f') {
    v = static_cast<unsigned>(c - 'a' + 10);
  } else {
    return false;
  }
  return true;
}

}  // namespace

bool parse_hex(std::string_view s, std::uint32_t& out) noexcept {
  if (s.empty() || s.size() > 8) return false;
  std::uint32_t value = 0;
  for (const char c : s) {
    unsigned digit = 0;
    if (!hex_value(c, digit)) return false;
    value = (value << 4) | digit;
  }
  out = value;
  return true;
}

std::string hex(std::uint32_t value, int width) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "%0*X", width, static_cast<unsigned>(value));
  return std::string(buf, static_cast<std::size_t>(width));
}

const char* comm_params(unsigned baud) noexcept {
  switch (baud) {
    case 115200: return "50000";
    case 921600: return "60000";
    default: return nullptr;
  }
}

unsigned baud_of_comm(std::string_view params) noexcept {
  if (params == kResetCommParams) return kResetBaud;
  for (const unsigned baud : {115200u, 921600u})
    if (params == comm_params(baud)) return baud;
  return 0;
}

namespace {

bool printable(char c) noexcept {
  const auto u = static_cast<unsigned char>(c);
  return (u >= 0x20 && u <= 0x7E) || c == '\n';
}

// A left-to-right reader over a payload: every take fails cleanly at the end of the input.
class Cursor {
 public:
  explicit Cursor(std::string_view s) noexcept : s_(s) {}

  bool at_end() const noexcept { return pos_ == s_.size(); }
  bool starts_with(std::string_view prefix) const noexcept {
    return s_.substr(pos_).substr(0, prefix.size()) == prefix;
  }
  bool next_is(char c) const noexcept { return pos_ < s_.size() && s_[pos_] == c; }
  void skip(std::size_t n) noexcept { pos_ = std::min(s_.size(), pos_ + n); }

  ParseError hex(std::size_t width, std::uint32_t& out) noexcept {
    if (s_.size() - pos_ < width) return ParseError::kTooShort;
    if (!parse_hex(s_.substr(pos_, width), out)) return ParseError::kBadHex;
    pos_ += width;
    return ParseError::kNone;
  }
  // Sign + (width - 1) decimal digits.
  ParseError signed_decimal(std::size_t width, long& out) noexcept {
    if (s_.size() - pos_ < width) return ParseError::kTooShort;
    const std::string_view field = s_.substr(pos_, width);
    if (field[0] != '+' && field[0] != '-') return ParseError::kBadNumber;
    long value = 0;
    for (std::size_t i = 1; i < field.size(); ++i) {
      if (field[i] < '0' || field[i] > '9') return ParseError::kBadNumber;
      value = value * 10 + (field[i] - '0');
    }
    out = field[0] == '-' ? -value : value;
    pos_ += width;
    return ParseError::kNone;
  }
  ParseError expect(char c) noexcept {
    if (at_end()) return ParseError::kTooShort;
    if (s_[pos_] != c) return ParseError::kBadRecord;
    ++pos_;
    return ParseError::kNone;
  }

 private:
  std::string_view s_;
  std::size_t pos_ = 0;
};

void append_hex(std::string& out, std::uint32_t value, int width) { out += hex(value, width); }

// Sign + (width - 1) digits of round(value * scale), clamped to what the digits can hold.
void append_signed(std::string& out, double value, double scale, int width) {
  long limit = 1;
  for (int i = 1; i < width; ++i) limit *= 10;
  limit -= 1;
  const double scaled = std::isfinite(value) ? value * scale : 0.0;
  const long n = std::clamp(std::lround(std::clamp(scaled, -1e12, 1e12)), -limit, limit);
  char buf[24];
  std::snprintf(buf, sizeof buf, "%c%0*ld", n < 0 ? '-' : '+', width - 1, n < 0 ? -n : n);
  out.append(buf, static_cast<std::size_t>(width));
}

constexpr std::string_view kMissing = "MISSING";
constexpr std::string_view kDisabled = "DISABLED";
constexpr std::string_view kUnoccupied = "UNOCCUPIED";

}  // namespace

std::uint16_t crc16(std::string_view data) noexcept {
  std::uint16_t crc = 0;
  for (const char c : data) {
    crc ^= static_cast<unsigned char>(c);
    for (int bit = 0; bit < 8; ++bit) {
      crc = (crc & 1u) ? static_cast<std::uint16_t>((crc >> 1) ^ 0xA001u) : static_cast<std::uint16_t>(crc >> 1);
    }
  }
  return crc;
}

std::string frame_command(std::string_view command) {
  std::string out(command);
  append_hex(out, crc16(command), 4);
  out.push_back('\r');
  return out;
}

std::string frame_plain_command(std::string_view name, std::string_view params) {
  std::string out(name);
  out.push_back(' ');
  out.append(params);
  out.push_back('\r');
  return out;
}

std::string frame_reply(std::string_view payload) {
  std::string out(payload);
  append_hex(out, crc16(payload), 4);
  out.push_back('\r');
  return out;
}

const char* describe(ErrorCode code) noexcept {
  switch (code) {
    case ErrorCode::kInvalidCommand: return "invalid command";
    case ErrorCode::kBadCommandCrc: return "bad command CRC";
    case ErrorCode::kTimeout: return "timeout";
    case ErrorCode::kWrongParameterCount: return "wrong parameter count";
    case ErrorCode::kInvalidPortHandle: return "invalid port handle";
    case ErrorCode::kInvalidInMode: return "invalid in current mode";
    case ErrorCode::kNotInitialised: return "not initialised";
    case ErrorCode::kNotEnabled: return "not enabled";
    case ErrorCode::kSystemNotInitialised: return "system not initialised";
  }
  return "unknown error";
}

const char* to_string(ParseError error) noexcept {
  switch (error) {
    case ParseError::kNone: return "ok";
    case ParseError::kTooShort: return "too short";
    case ParseError::kBadCrcField: return "no CRC field";
    case ParseError::kCrcMismatch: return "CRC mismatch";
    case ParseError::kBadHex: return "bad hex field";
    case ParseError::kBadNumber: return "bad number field";
    case ParseError::kBadRecord: return "unexpected token";
    case ParseError::kTooManyHandles: return "too many handles";
    case ParseError::kTrailing: return "trailing characters";
    case ParseError::kBadValue: return "impossible value";
    case ParseError::kBadCommand: return "no command name";
  }
  return "unknown";
}

bool has_unprintable(std::string_view line) noexcept {
  return std::any_of(line.begin(), line.end(), [](char c) { return !printable(c); });
}

ParseError check_reply(std::string_view raw, Reply& out) noexcept {
  out = Reply{};
  if (!raw.empty() && raw.back() == '\r') raw.remove_suffix(1);
  if (raw.size() < 5) return ParseError::kTooShort;  // at least one payload byte + CRC
  std::uint32_t crc = 0;
  if (!parse_hex(raw.substr(raw.size() - 4), crc)) return ParseError::kBadCrcField;
  const std::string_view body = raw.substr(0, raw.size() - 4);

  // A payload is printable, so it can only start after the last unprintable byte.
  std::size_t first = 0;
  for (std::size_t i = body.size(); i > 0; --i) {
    if (!printable(body[i - 1])) {
      first = i;
      break;
    }
  }
  for (std::size_t start = first; start < body.size(); ++start) {
    const std::string_view candidate = body.substr(start);
    if (crc16(candidate) != crc) continue;
    out.payload = candidate;
    out.skipped_bytes = start;
    if (candidate.substr(0, 5) == "ERROR") {
      std::uint32_t code = 0;
      if (candidate.size() != 7) return ParseError::kBadRecord;
      if (!parse_hex(candidate.substr(5), code)) return ParseError::kBadHex;
      out.is_error = true;
      out.error = static_cast<ErrorCode>(code);
    }
    return ParseError::kNone;
  }
  return ParseError::kCrcMismatch;
}

ParseError parse_command(std::string_view line, Command& out) noexcept {
  out = Command{};
  if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
  const std::size_t colon = line.find(':');
  const std::size_t space = line.find(' ');
  if (colon != std::string_view::npos && (space == std::string_view::npos || colon < space)) {
    out.name = line.substr(0, colon);
    out.has_crc = true;
    const std::string_view rest = line.substr(colon + 1);
    if (rest.size() < 4) {
      out.params = rest;
      out.crc_ok = false;
    } else {
      out.params = rest.substr(0, rest.size() - 4);
      std::uint32_t crc = 0;
      out.crc_ok = parse_hex(rest.substr(rest.size() - 4), crc) && crc16(line.substr(0, line.size() - 4)) == crc;
    }
  } else if (space != std::string_view::npos) {
    out.name = line.substr(0, space);
    out.params = line.substr(space + 1);
  } else {
    out.name = line;
  }
  return out.name.empty() ? ParseError::kBadCommand : ParseError::kNone;
}

ParseError parse_phsr(std::string_view payload, PortHandleList& out) noexcept {
  out = PortHandleList{};
  Cursor in(payload);
  std::uint32_t count = 0;
  if (const auto e = in.hex(2, count); e != ParseError::kNone) return e;
  if (count > static_cast<std::uint32_t>(kMaxHandles)) return ParseError::kTooManyHandles;
  for (std::uint32_t i = 0; i < count; ++i) {
    std::uint32_t handle = 0;
    std::uint32_t status = 0;
    if (const auto e = in.hex(2, handle); e != ParseError::kNone) return e;
    if (const auto e = in.hex(3, status); e != ParseError::kNone) return e;
    out.entries[i] = {static_cast<PortHandle>(handle), static_cast<std::uint16_t>(status)};
  }
  if (!in.at_end()) return ParseError::kTrailing;
  out.count = static_cast<int>(count);
  return ParseError::kNone;
}

std::string format_phsr(const PortHandleList& list) {
  std::string out;
  const int count = std::clamp(list.count, 0, kMaxHandles);
  append_hex(out, static_cast<std::uint32_t>(count), 2);
  for (int i = 0; i < count; ++i) {
    append_hex(out, list.entries[i].handle, 2);
    append_hex(out, list.entries[i].status & 0xFFFu, 3);
  }
  return out;
}

ParseError parse_tx(std::string_view payload, TxReply& out) noexcept {
  out = TxReply{};
  Cursor in(payload);
  std::uint32_t count = 0;
  if (const auto e = in.hex(2, count); e != ParseError::kNone) return e;
  if (count > static_cast<std::uint32_t>(kMaxHandles)) return ParseError::kTooManyHandles;
  for (std::uint32_t i = 0; i < count; ++i) {
    TxRecord& r = out.records[i];
    std::uint32_t handle = 0;
    if (const auto e = in.hex(2, handle); e != ParseError::kNone) return e;
    r.handle = static_cast<PortHandle>(handle);
    bool status_follows = true;
    if (in.starts_with(kMissing)) {
      r.state = HandleState::kMissing;
      in.skip(kMissing.size());
    } else if (in.starts_with(kDisabled) || in.starts_with(kUnoccupied)) {
      const bool disabled = in.starts_with(kDisabled);
      r.state = disabled ? HandleState::kDisabled : HandleState::kUnoccupied;
      in.skip(disabled ? kDisabled.size() : kUnoccupied.size());
      // Tolerated both ways: the record may end right after the keyword.
      status_follows = !in.next_is('\n');
    } else {
      r.state = HandleState::kValid;
      long v = 0;
      for (int k = 0; k < 4; ++k) {
        if (const auto e = in.signed_decimal(6, v); e != ParseError::kNone) return e;
        r.q[k] = static_cast<double>(v) * 1e-4;
      }
      for (int k = 0; k < 3; ++k) {
        if (const auto e = in.signed_decimal(7, v); e != ParseError::kNone) return e;
        r.position_mm[k] = static_cast<double>(v) * 0.01;
      }
      if (const auto e = in.signed_decimal(6, v); e != ParseError::kNone) return e;
      r.rms_mm = static_cast<double>(v) * 1e-4;
      // The wire's 1e-4 resolution keeps a real rotation within a few 1e-4 of unit length.
      const double norm2 = r.q[0] * r.q[0] + r.q[1] * r.q[1] + r.q[2] * r.q[2] + r.q[3] * r.q[3];
      if (norm2 < 0.81 || norm2 > 1.21) return ParseError::kBadValue;
    }
    if (status_follows) {
      if (const auto e = in.hex(8, r.port_status); e != ParseError::kNone) return e;
      if (const auto e = in.hex(8, r.frame); e != ParseError::kNone) return e;
      r.has_status = true;
    }
    if (const auto e = in.expect('\n'); e != ParseError::kNone) return e;
  }
  std::uint32_t system = 0;
  if (const auto e = in.hex(4, system); e != ParseError::kNone) return e;
  if (!in.at_end()) return ParseError::kTrailing;
  out.count = static_cast<int>(count);
  out.system_status = static_cast<std::uint16_t>(system);
  return ParseError::kNone;
}

std::string format_tx(const TxReply& reply) {
  std::string out;
  const int count = std::clamp(reply.count, 0, kMaxHandles);
  append_hex(out, static_cast<std::uint32_t>(count), 2);
  for (int i = 0; i < count; ++i) {
    const TxRecord& r = reply.records[i];
    append_hex(out, r.handle, 2);
    bool status = true;
    switch (r.state) {
      case HandleState::kValid:
        for (const double q : r.q) append_signed(out, q, 1e4, 6);
        for (const double p : r.position_mm) append_signed(out, p, 100.0, 7);
        append_signed(out, r.rms_mm, 1e4, 6);
        break;
      case HandleState::kMissing: out.append(kMissing); break;
      case HandleState::kDisabled:
        out.append(kDisabled);
        status = r.has_status;
        break;
      case HandleState::kUnoccupied:
        out.append(kUnoccupied);
        status = r.has_status;
        break;
    }
    if (status) {
      append_hex(out, r.port_status, 8);
      append_hex(out, r.frame, 8);
    }
    out.push_back('\n');
  }
  append_hex(out, reply.system_status, 4);
  return out;
}

}  // namespace softarm::hardware::ndi
