// The NDI Combined API (Aurora, Polaris) as pure functions: CRC, command framing, reply checking
// and the parsers / formatters of the replies the tracker driver and its emulator exchange
// (PHSR, TX option 0001). No I/O, no allocation in the parsers; malformed input is a ParseError,
// never undefined behaviour. Every protocol fact here is from HARDWARE.md, "NDI Combined API".
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

namespace softarm::hardware::ndi {

// Upper-case hex of `value` in exactly `width` digits ("0A"), as the Combined API writes port
// handles, error codes, status words and CRCs.
std::string hex(std::uint32_t value, int width);
// 1 to 8 hex digits of either case; false on anything else.
bool parse_hex(std::string_view s, std::uint32_t& out) noexcept;
// The rate a device listens at after power-up, a serial break or RESET, and the COMM parameters
// that bring it back there (9600 8N1, no handshake): what a session leaves behind at its end.
inline constexpr unsigned kResetBaud = 9600;
inline constexpr const char* kResetCommParams = "00000";
// The COMM parameters of a streaming baud rate, 8N1 without handshake (HARDWARE.md): "50000" for
// 115200, "60000" for 921600; nullptr for any other rate. baud_of_comm is the inverse for those
// and for kResetCommParams (9600); 0 for anything else.
const char* comm_params(unsigned baud) noexcept;
unsigned baud_of_comm(std::string_view params) noexcept;

// CRC-16/ARC (poly 0xA001 reflected, init 0, no final xor), as NDI puts after every command and
// reply.
std::uint16_t crc16(std::string_view data) noexcept;

// The CRC form of a command: "NAME:params" + 4 uppercase hex CRC of "NAME:params" + '\r'.
// `command` is "NAME:params" (e.g. "INIT:", "TX:0001").
std::string frame_command(std::string_view command);
// The plain form: "NAME params\r", no CRC (a device accepts both).
std::string frame_plain_command(std::string_view name, std::string_view params);
// payload + 4 uppercase hex CRC of the payload + '\r': how the device frames every reply.
std::string frame_reply(std::string_view payload);

// ERRORxx codes (HARDWARE.md lists these; others keep their number and read "unknown error").
enum class ErrorCode : std::uint8_t {
  kInvalidCommand = 0x01,
  kBadCommandCrc = 0x04,
  kTimeout = 0x05,
  kWrongParameterCount = 0x07,
  kInvalidPortHandle = 0x08,
  kInvalidInMode = 0x0C,
  kNotInitialised = 0x0E,
  kNotEnabled = 0x0F,
  kSystemNotInitialised = 0x10,
};

// The meaning of an error code in words, e.g. "invalid in current mode".
const char* describe(ErrorCode code) noexcept;

enum class ParseError : std::uint8_t {
  kNone,
  kTooShort,        // ends before a field it must have
  kBadCrcField,     // the last 4 characters are not hex
  kCrcMismatch,     // no CRC matches (also after skipping leading garbage)
  kBadHex,          // a hex field holds something else
  kBadNumber,       // a signed decimal field is not sign + digits
  kBadRecord,       // an unexpected token where a record, '\n' or a keyword must be
  kTooManyHandles,  // more handles than kMaxHandles
  kTrailing,        // characters after the last field
  kBadValue,        // well formed but impossible (e.g. a quaternion far from unit length)
  kBadCommand,      // a command line without a name
};

const char* to_string(ParseError error) noexcept;

// ---------------------------------------------------------------------------------------------
// Replies

struct Reply {
  std::string_view payload;       // between any skipped garbage and the CRC; a view into `raw`
  std::size_t skipped_bytes = 0;  // bytes before the payload that no CRC covered (line noise)
  bool is_error = false;          // payload is ERRORxx
  ErrorCode error{};              // when is_error
};

// Checks one reply line as read (one trailing '\r' is stripped if present). The payload is the
// longest printable suffix whose CRC matches the last 4 hex characters, so bytes a noisy line put
// in front of a reply are skipped (Reply::skipped_bytes > 0); a caller that then cannot parse
// that payload should treat the line as a CRC error, since a short suffix can match by chance.
ParseError check_reply(std::string_view raw, Reply& out) noexcept;

// true if the line holds a byte no reply can contain (replies are printable ASCII and '\n').
bool has_unprintable(std::string_view line) noexcept;

// ---------------------------------------------------------------------------------------------
// Commands (the emulator's side)

struct Command {
  std::string_view name;    // e.g. "TX"
  std::string_view params;  // e.g. "0001" (without the CRC)
  bool has_crc = false;     // "NAME:params" + CRC form
  bool crc_ok = true;       // CRC form only: the CRC matched
};

// Parses "NAME:paramsCRC" or "NAME params" or a bare "NAME" (one trailing '\r' is stripped).
// A CRC form whose last 4 characters are missing or wrong gives crc_ok = false, not an error.
ParseError parse_command(std::string_view line, Command& out) noexcept;

// ---------------------------------------------------------------------------------------------
// PHSR: "NN" handles, then NN x ("hh" + 3 hex status)

inline constexpr int kMaxHandles = 16;
using PortHandle = std::uint8_t;

struct PortHandleEntry {
  PortHandle handle = 0;
  std::uint16_t status = 0;  // 3 hex digits
};

struct PortHandleList {
  int count = 0;
  std::array<PortHandleEntry, kMaxHandles> entries{};
};

ParseError parse_phsr(std::string_view payload, PortHandleList& out) noexcept;
std::string format_phsr(const PortHandleList& list);

// ---------------------------------------------------------------------------------------------
// TX:0001

// Port status bits.
inline constexpr std::uint32_t kPortToolInPort = 0x01;
inline constexpr std::uint32_t kPortInitialised = 0x10;
inline constexpr std::uint32_t kPortEnabled = 0x20;
inline constexpr std::uint32_t kPortOutOfVolume = 0x40;
inline constexpr std::uint32_t kPortPartlyInVolume = 0x80;
// System status bits.
inline constexpr std::uint16_t kSystemSyncError = 0x01;
inline constexpr std::uint16_t kSystemCrcError = 0x04;
inline constexpr std::uint16_t kSystemHardwareFailure = 0x10;

enum class HandleState : std::uint8_t { kValid, kMissing, kDisabled, kUnoccupied };

struct TxRecord {
  PortHandle handle = 0;
  HandleState state = HandleState::kMissing;
  // kValid only. Quaternion scalar first (x 1e-4 on the wire), position x 0.01 mm, RMS x 1e-4 mm.
  std::array<double, 4> q{1.0, 0.0, 0.0, 0.0};  // q0 qx qy qz
  std::array<double, 3> position_mm{0.0, 0.0, 0.0};
  double rms_mm = 0.0;
  // All states but where a DISABLED / UNOCCUPIED record ends right after its keyword.
  bool has_status = false;
  std::uint32_t port_status = 0;
  std::uint32_t frame = 0;
};

struct TxReply {
  int count = 0;
  std::array<TxRecord, kMaxHandles> records{};
  std::uint16_t system_status = 0;
};

// Parses a TX:0001 payload (the reply without CRC and '\r').
ParseError parse_tx(std::string_view payload, TxReply& out) noexcept;
// The payload a device would send for `reply` (values rounded to the wire's resolution and
// clamped to its digits).
std::string format_tx(const TxReply& reply);

}  // namespace softarm::hardware::ndi
