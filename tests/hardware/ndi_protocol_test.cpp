// The NDI Combined API's pure functions against HARDWARE.md: its CRC vectors, its two TX example
// replies (CRC included), the PHSR layout, ERRORxx codes, garbage in front of a reply, and
// malformed or truncated input (a typed error, never a crash).
#include "hardware/ndi_protocol.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <set>
#include <string>
#include <string_view>

namespace softarm::hardware::ndi {
namespace {

using namespace std::string_view_literals;

// HARDWARE.md's TX:0001 examples, as the device sends them.
constexpr std::string_view kTxValid =
    "010A+10000+00000+00000+00000+001000-002050-015025+00123000000310000ABCD\n0000AD49\r";
constexpr std::string_view kTxMissing = "010AMISSING000000310000ABCE\n000022CF\r";

std::string_view payload_of(std::string_view wire) {
  Reply reply;
  EXPECT_EQ(check_reply(wire, reply), ParseError::kNone) << wire;
  return reply.payload;
}

TEST(NdiCrc, HardwareMdVectors) {
  EXPECT_EQ(crc16("123456789"), 0xBB3D);
  EXPECT_EQ(crc16("INIT:"), 0xE3A5);
  EXPECT_EQ(crc16("OKAY"), 0xA896);
  EXPECT_EQ(crc16("RESET"), 0xBE6F);
  EXPECT_EQ(crc16("TX:0001"), 0x031A);
  EXPECT_EQ(crc16("PHSR:02"), 0xE17E);
  EXPECT_EQ(crc16("TSTART:"), 0x5423);
  EXPECT_EQ(crc16("PENA:0AD"), 0xAD1E);
  EXPECT_EQ(crc16("ERROR0C"), 0x4E42);
  EXPECT_EQ(crc16(""), 0x0000);  // init 0, no final xor
}

// COMM: the two streaming rates, and the way back to 9600 a session ends with (issue 9, item 11).
TEST(NdiComm, StreamingRatesAndTheResetRate) {
  EXPECT_STREQ(ndi::comm_params(115200), "50000");
  EXPECT_STREQ(ndi::comm_params(921600), "60000");
  EXPECT_EQ(ndi::comm_params(9600), nullptr) << "9600 is no streaming rate (40 Hz of TX replies do not fit)";
  EXPECT_EQ(ndi::comm_params(57600), nullptr);
  EXPECT_EQ(ndi::baud_of_comm("50000"), 115200u);
  EXPECT_EQ(ndi::baud_of_comm("60000"), 921600u);
  EXPECT_EQ(ndi::baud_of_comm(ndi::kResetCommParams), ndi::kResetBaud);
  EXPECT_EQ(ndi::kResetBaud, 9600u);
  EXPECT_EQ(ndi::baud_of_comm("50001"), 0u);  // handshake: not supported
  EXPECT_EQ(ndi::baud_of_comm(""), 0u);
}

TEST(NdiFraming, CommandsCarryTheirCrcAndCarriageReturn) {
  EXPECT_EQ(frame_command("INIT:"), "INIT:E3A5\r");
  EXPECT_EQ(frame_command("TX:0001"), "TX:0001031A\r");
  EXPECT_EQ(frame_command("PHSR:02"), "PHSR:02E17E\r");
  EXPECT_EQ(frame_command("TSTART:"), "TSTART:5423\r");
  EXPECT_EQ(frame_command("PENA:0AD"), "PENA:0ADAD1E\r");
  EXPECT_EQ(frame_plain_command("RESET", ""), "RESET \r");
  EXPECT_EQ(frame_plain_command("PENA", "0AD"), "PENA 0AD\r");
}

TEST(NdiFraming, RepliesCarryTheirCrc) {
  EXPECT_EQ(frame_reply("OKAY"), "OKAYA896\r");
  EXPECT_EQ(frame_reply("RESET"), "RESETBE6F\r");
  EXPECT_EQ(frame_reply("ERROR0C"), "ERROR0C4E42\r");
}

TEST(NdiReply, OkayWithAndWithoutCarriageReturn) {
  for (const std::string_view wire : {"OKAYA896\r"sv, "OKAYA896"sv, "OKAYa896"sv}) {
    Reply reply;
    ASSERT_EQ(check_reply(wire, reply), ParseError::kNone) << wire;
    EXPECT_EQ(reply.payload, "OKAY");
    EXPECT_FALSE(reply.is_error);
    EXPECT_EQ(reply.skipped_bytes, 0u);
  }
}

TEST(NdiReply, ErrorCodeIsTypedAndExplained) {
  Reply reply;
  ASSERT_EQ(check_reply("ERROR0C4E42\r", reply), ParseError::kNone);
  EXPECT_TRUE(reply.is_error);
  EXPECT_EQ(reply.error, ErrorCode::kInvalidInMode);
  EXPECT_STREQ(describe(reply.error), "invalid in current mode");

  // Every code HARDWARE.md lists has its own meaning; others are unknown but keep their number.
  std::set<std::string> meanings;
  for (const int code : {0x01, 0x04, 0x05, 0x07, 0x08, 0x0C, 0x0E, 0x0F, 0x10}) {
    const char* m = describe(static_cast<ErrorCode>(code));
    EXPECT_STRNE(m, "unknown error") << code;
    meanings.insert(m);
    char hex[3];
    std::snprintf(hex, sizeof hex, "%02X", code);
    ASSERT_EQ(check_reply(frame_reply(std::string("ERROR") + hex), reply), ParseError::kNone);
    EXPECT_TRUE(reply.is_error);
    EXPECT_EQ(static_cast<int>(reply.error), code);
  }
  EXPECT_EQ(meanings.size(), 9u);
  EXPECT_STREQ(describe(ErrorCode::kNotInitialised), "not initialised");
  EXPECT_STREQ(describe(static_cast<ErrorCode>(0x33)), "unknown error");
}

TEST(NdiReply, BadCrcIsAMismatch) {
  Reply reply;
  EXPECT_EQ(check_reply("OKAYA897\r", reply), ParseError::kCrcMismatch);
  EXPECT_EQ(check_reply("OKAZA896\r", reply), ParseError::kCrcMismatch);
  std::string tx(kTxValid);
  tx[10] = '1';  // one digit of Qx
  EXPECT_EQ(check_reply(tx, reply), ParseError::kCrcMismatch);
}

TEST(NdiReply, TooShortOrNoCrcField) {
  Reply reply;
  EXPECT_EQ(check_reply("", reply), ParseError::kTooShort);
  EXPECT_EQ(check_reply("\r", reply), ParseError::kTooShort);
  EXPECT_EQ(check_reply("A896\r", reply), ParseError::kTooShort);  // a CRC without a payload
  EXPECT_EQ(check_reply("OKAY\r", reply), ParseError::kTooShort);
  EXPECT_EQ(check_reply("OKAYZ896\r", reply), ParseError::kBadCrcField);
  EXPECT_EQ(check_reply("OKAY A896\r", reply), ParseError::kCrcMismatch);
}

TEST(NdiReply, MalformedErrorReplies) {
  Reply reply;
  EXPECT_EQ(check_reply(frame_reply("ERROR0"), reply), ParseError::kBadRecord);
  EXPECT_EQ(check_reply(frame_reply("ERROR0C1"), reply), ParseError::kBadRecord);
  EXPECT_EQ(check_reply(frame_reply("ERRORZZ"), reply), ParseError::kBadHex);
}

TEST(NdiReply, GarbageBeforeAReplyIsSkipped) {
  Reply reply;
  // Unprintable noise, then printable junk: the payload starts where the CRC matches.
  const std::string noisy = std::string("\x13\xfe\x00~noise", 9) + "OKAYA896\r";
  ASSERT_EQ(check_reply(noisy, reply), ParseError::kNone);
  EXPECT_EQ(reply.payload, "OKAY");
  EXPECT_EQ(reply.skipped_bytes, 9u);

  // The tail of an earlier reply (printable) in front of a TX reply.
  const std::string leftover = "0000AD49" + std::string(kTxValid);
  ASSERT_EQ(check_reply(leftover, reply), ParseError::kNone);
  EXPECT_EQ(reply.skipped_bytes, 8u);
  EXPECT_EQ(reply.payload, "010A+10000+00000+00000+00000+001000-002050-015025+00123000000310000ABCD\n0000");

  const std::string error = "\xff\xff" + frame_reply("ERROR04");
  ASSERT_EQ(check_reply(error, reply), ParseError::kNone);
  EXPECT_TRUE(reply.is_error);
  EXPECT_EQ(reply.error, ErrorCode::kBadCommandCrc);
  EXPECT_EQ(reply.skipped_bytes, 2u);

  // Noise inside a reply cannot be skipped: no printable suffix carries the CRC.
  std::string broken(kTxValid);
  broken[20] = '\x01';
  EXPECT_EQ(check_reply(broken, reply), ParseError::kCrcMismatch);
}

TEST(NdiReply, UnprintableBytes) {
  EXPECT_FALSE(has_unprintable("010A+10000\n0000"));
  EXPECT_TRUE(has_unprintable(std::string("OK\0AY", 5)));
  EXPECT_TRUE(has_unprintable("\x13"));
  EXPECT_TRUE(has_unprintable("\xfe"));
  EXPECT_TRUE(has_unprintable("a\tb"));
}

TEST(NdiCommand, CrcForm) {
  Command cmd;
  ASSERT_EQ(parse_command("TX:0001031A\r", cmd), ParseError::kNone);
  EXPECT_EQ(cmd.name, "TX");
  EXPECT_EQ(cmd.params, "0001");
  EXPECT_TRUE(cmd.has_crc);
  EXPECT_TRUE(cmd.crc_ok);

  ASSERT_EQ(parse_command("INIT:E3A5", cmd), ParseError::kNone);
  EXPECT_EQ(cmd.name, "INIT");
  EXPECT_EQ(cmd.params, "");
  EXPECT_TRUE(cmd.crc_ok);

  ASSERT_EQ(parse_command("PENA:0ADAD1E\r", cmd), ParseError::kNone);
  EXPECT_EQ(cmd.params, "0AD");
  EXPECT_TRUE(cmd.crc_ok);

  ASSERT_EQ(parse_command("INIT:E3A6\r", cmd), ParseError::kNone);
  EXPECT_TRUE(cmd.has_crc);
  EXPECT_FALSE(cmd.crc_ok);
  ASSERT_EQ(parse_command("INIT:\r", cmd), ParseError::kNone);  // CRC form without its CRC
  EXPECT_FALSE(cmd.crc_ok);
  ASSERT_EQ(parse_command("TX:0001XYZW\r", cmd), ParseError::kNone);
  EXPECT_FALSE(cmd.crc_ok);
}

TEST(NdiCommand, PlainForm) {
  Command cmd;
  ASSERT_EQ(parse_command("RESET \r", cmd), ParseError::kNone);
  EXPECT_EQ(cmd.name, "RESET");
  EXPECT_EQ(cmd.params, "");
  EXPECT_FALSE(cmd.has_crc);
  ASSERT_EQ(parse_command("PENA 0AD", cmd), ParseError::kNone);
  EXPECT_EQ(cmd.name, "PENA");
  EXPECT_EQ(cmd.params, "0AD");
  ASSERT_EQ(parse_command("INIT", cmd), ParseError::kNone);
  EXPECT_EQ(cmd.name, "INIT");
  EXPECT_FALSE(cmd.has_crc);
  EXPECT_EQ(parse_command("", cmd), ParseError::kBadCommand);
  EXPECT_EQ(parse_command("\r", cmd), ParseError::kBadCommand);
  EXPECT_EQ(parse_command(":E3A5", cmd), ParseError::kBadCommand);
  EXPECT_EQ(parse_command(" 0001", cmd), ParseError::kBadCommand);
}

TEST(NdiPhsr, ParsesHandlesAndStatus) {
  PortHandleList list;
  ASSERT_EQ(parse_phsr("020A0010B031", list), ParseError::kNone);
  ASSERT_EQ(list.count, 2);
  EXPECT_EQ(list.entries[0].handle, 0x0A);
  EXPECT_EQ(list.entries[0].status, 0x001);
  EXPECT_EQ(list.entries[1].handle, 0x0B);
  EXPECT_EQ(list.entries[1].status, 0x031);
  EXPECT_EQ(format_phsr(list), "020A0010B031");

  ASSERT_EQ(parse_phsr("00", list), ParseError::kNone);
  EXPECT_EQ(list.count, 0);
}

TEST(NdiPhsr, MalformedReplies) {
  PortHandleList list;
  EXPECT_EQ(parse_phsr("", list), ParseError::kTooShort);
  EXPECT_EQ(parse_phsr("0", list), ParseError::kTooShort);
  EXPECT_EQ(parse_phsr("01", list), ParseError::kTooShort);
  EXPECT_EQ(parse_phsr("010A", list), ParseError::kTooShort);
  EXPECT_EQ(parse_phsr("010A00", list), ParseError::kTooShort);
  EXPECT_EQ(parse_phsr("020A001", list), ParseError::kTooShort);
  EXPECT_EQ(parse_phsr("ZZ", list), ParseError::kBadHex);
  EXPECT_EQ(parse_phsr("010G001", list), ParseError::kBadHex);
  EXPECT_EQ(parse_phsr("010A001X", list), ParseError::kTrailing);
  EXPECT_EQ(parse_phsr("000A001", list), ParseError::kTrailing);
  EXPECT_EQ(parse_phsr("11", list), ParseError::kTooManyHandles);  // 17 > kMaxHandles
  EXPECT_EQ(list.count, 0);                                        // nothing half-parsed is reported
}

TEST(NdiTx, HardwareMdValidExample) {
  TxReply tx;
  ASSERT_EQ(parse_tx(payload_of(kTxValid), tx), ParseError::kNone);
  ASSERT_EQ(tx.count, 1);
  const TxRecord& r = tx.records[0];
  EXPECT_EQ(r.handle, 0x0A);
  EXPECT_EQ(r.state, HandleState::kValid);
  EXPECT_DOUBLE_EQ(r.q[0], 1.0);
  EXPECT_DOUBLE_EQ(r.q[1], 0.0);
  EXPECT_DOUBLE_EQ(r.q[2], 0.0);
  EXPECT_DOUBLE_EQ(r.q[3], 0.0);
  EXPECT_NEAR(r.position_mm[0], 10.00, 1e-12);
  EXPECT_NEAR(r.position_mm[1], -20.50, 1e-12);
  EXPECT_NEAR(r.position_mm[2], -150.25, 1e-12);
  EXPECT_NEAR(r.rms_mm, 0.0123, 1e-12);
  EXPECT_TRUE(r.has_status);
  EXPECT_EQ(r.port_status, 0x31u);  // in port, initialised, enabled
  EXPECT_EQ(r.port_status & kPortOutOfVolume, 0u);
  EXPECT_EQ(r.frame, 0xABCDu);
  EXPECT_EQ(tx.system_status, 0u);
}

TEST(NdiTx, HardwareMdMissingExample) {
  TxReply tx;
  ASSERT_EQ(parse_tx(payload_of(kTxMissing), tx), ParseError::kNone);
  ASSERT_EQ(tx.count, 1);
  EXPECT_EQ(tx.records[0].handle, 0x0A);
  EXPECT_EQ(tx.records[0].state, HandleState::kMissing);
  EXPECT_EQ(tx.records[0].port_status, 0x31u);
  EXPECT_EQ(tx.records[0].frame, 0xABCEu);
  EXPECT_EQ(tx.system_status, 0u);
}

TEST(NdiTx, FormatReproducesTheExamplesByteForByte) {
  TxReply tx;
  tx.count = 1;
  TxRecord& r = tx.records[0];
  r.handle = 0x0A;
  r.state = HandleState::kValid;
  r.position_mm = {10.0, -20.5, -150.25};
  r.rms_mm = 0.0123;
  r.has_status = true;
  r.port_status = 0x31;
  r.frame = 0xABCD;
  EXPECT_EQ(frame_reply(format_tx(tx)), kTxValid);

  r.state = HandleState::kMissing;
  r.frame = 0xABCE;
  EXPECT_EQ(frame_reply(format_tx(tx)), kTxMissing);
}

TEST(NdiTx, SeveralHandlesRoundTrip) {
  TxReply tx;
  tx.count = 3;
  tx.system_status = kSystemCrcError;
  TxRecord& a = tx.records[0];
  a.handle = 0x0A;
  a.state = HandleState::kValid;
  a.q = {0.7071, -0.7071, 0.0, 0.0};
  a.position_mm = {-1234.56, 0.01, 9999.99};
  a.rms_mm = 0.5;
  a.has_status = true;
  a.port_status = 0x71;  // out of volume
  a.frame = 0xFFFFFFFF;
  TxRecord& b = tx.records[1];
  b.handle = 0x0B;
  b.state = HandleState::kMissing;
  b.has_status = true;
  b.port_status = 0x31;
  b.frame = 7;
  TxRecord& c = tx.records[2];
  c.handle = 0xFE;
  c.state = HandleState::kDisabled;

  const std::string payload = format_tx(tx);
  TxReply back;
  ASSERT_EQ(parse_tx(payload, back), ParseError::kNone) << payload;
  ASSERT_EQ(back.count, 3);
  EXPECT_EQ(back.system_status, kSystemCrcError);
  for (int k = 0; k < 4; ++k) EXPECT_NEAR(back.records[0].q[k], a.q[k], 1e-12);
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(back.records[0].position_mm[k], a.position_mm[k], 1e-9);
  EXPECT_NEAR(back.records[0].rms_mm, 0.5, 1e-12);
  EXPECT_NE(back.records[0].port_status & kPortOutOfVolume, 0u);
  EXPECT_EQ(back.records[0].frame, 0xFFFFFFFFu);
  EXPECT_EQ(back.records[1].state, HandleState::kMissing);
  EXPECT_EQ(back.records[1].frame, 7u);
  EXPECT_EQ(back.records[2].handle, 0xFE);
  EXPECT_EQ(back.records[2].state, HandleState::kDisabled);
  EXPECT_FALSE(back.records[2].has_status);
  EXPECT_EQ(format_tx(back), payload);
}

TEST(NdiTx, DisabledAndUnoccupiedWithOrWithoutStatus) {
  TxReply tx;
  ASSERT_EQ(parse_tx("020ADISABLED\n0BUNOCCUPIED000000010000000A\n0000", tx), ParseError::kNone);
  ASSERT_EQ(tx.count, 2);
  EXPECT_EQ(tx.records[0].state, HandleState::kDisabled);
  EXPECT_FALSE(tx.records[0].has_status);
  EXPECT_EQ(tx.records[1].state, HandleState::kUnoccupied);
  EXPECT_TRUE(tx.records[1].has_status);
  EXPECT_EQ(tx.records[1].port_status, 0x01u);
  EXPECT_EQ(tx.records[1].frame, 0x0Au);
}

TEST(NdiTx, FormatRoundsAndClampsToTheWire) {
  TxReply tx;
  tx.count = 1;
  TxRecord& r = tx.records[0];
  r.handle = 0x01;
  r.state = HandleState::kValid;
  r.q = {0.70710678, 0.0, 0.70710678, -0.000049};
  r.position_mm = {1e9, -1e9, std::nan("")};
  r.rms_mm = -0.00004;
  r.has_status = true;
  EXPECT_EQ(format_tx(tx), std::string("0101") + "+07071+00000+07071+00000" + "+999999-999999+000000" + "+00000" +
                               "00000000" + "00000000" + "\n0000");
}

TEST(NdiTx, EveryTruncationIsAnError) {
  const std::string payload(payload_of(kTxValid));
  TxReply tx;
  for (std::size_t n = 0; n < payload.size(); ++n) {
    EXPECT_NE(parse_tx(payload.substr(0, n), tx), ParseError::kNone) << n;
    EXPECT_EQ(tx.count, 0) << n;
  }
  const std::string missing(payload_of(kTxMissing));
  for (std::size_t n = 0; n < missing.size(); ++n) {
    EXPECT_NE(parse_tx(missing.substr(0, n), tx), ParseError::kNone) << n;
  }
}

TEST(NdiTx, MalformedFields) {
  const std::string good(payload_of(kTxValid));
  TxReply tx;
  const auto with = [&](std::size_t at, char c) {
    std::string s = good;
    s[at] = c;
    return s;
  };
  EXPECT_EQ(parse_tx(with(0, 'X'), tx), ParseError::kBadHex);      // handle count
  EXPECT_EQ(parse_tx(with(2, 'G'), tx), ParseError::kBadHex);      // handle
  EXPECT_EQ(parse_tx(with(4, '*'), tx), ParseError::kBadNumber);   // Q0 sign
  EXPECT_EQ(parse_tx(with(6, 'a'), tx), ParseError::kBadNumber);   // Q0 digit
  EXPECT_EQ(parse_tx(with(28, ' '), tx), ParseError::kBadNumber);  // X sign
  EXPECT_EQ(parse_tx(with(52, 'x'), tx), ParseError::kBadNumber);  // RMS digit
  EXPECT_EQ(parse_tx(with(58, 'Z'), tx), ParseError::kBadHex);     // port status
  EXPECT_EQ(parse_tx(with(70, 'Q'), tx), ParseError::kBadHex);     // frame number
  EXPECT_EQ(parse_tx(with(71, 'X'), tx), ParseError::kBadRecord);  // the record's '\n'
  EXPECT_EQ(parse_tx(with(73, 'g'), tx), ParseError::kBadHex);     // system status
  EXPECT_EQ(parse_tx(good + "0", tx), ParseError::kTrailing);
  EXPECT_EQ(parse_tx("020AMISSING000000310000ABCE\n0000", tx), ParseError::kTooShort);  // 2nd record
  EXPECT_EQ(parse_tx("11", tx), ParseError::kTooManyHandles);
  EXPECT_EQ(parse_tx("010AMISSINX000000310000ABCE\n0000", tx), ParseError::kBadNumber);
  // A zero quaternion is no rotation.
  EXPECT_EQ(parse_tx("010A+00000+00000+00000+00000+001000-002050-015025+00123000000310000ABCD\n0000", tx),
            ParseError::kBadValue);
  EXPECT_EQ(parse_tx("00\n0000", tx), ParseError::kBadHex);
  TxReply empty;
  ASSERT_EQ(parse_tx("000000", empty), ParseError::kNone);  // no handles, system status 0
  EXPECT_EQ(empty.count, 0);
}

}  // namespace
}  // namespace softarm::hardware::ndi
