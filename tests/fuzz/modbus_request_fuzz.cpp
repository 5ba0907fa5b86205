// Modbus TCP requests into softarm's Modbus emulator (hardware/modbus_emulator.cpp), the one
// place our code reads a Modbus request: libmodbus's modbus_receive frames it, then the
// emulator's own handling (unit id, function, address and count against its outputs and
// read-back registers, the write callback) and modbus_reply. Each input is one TCP connection to
// a real emulator on 127.0.0.1: the requests are sent, the sending side closed, and every answer
// read until the emulator hangs up, so each input is handled whole before the next. Beyond
// memory and UB: every write the emulator reports lies inside its output registers.
//
// The input is a list of requests, 6 bytes each: unit id, function (low 2 bits: read holding
// registers, read input registers, write single register, write multiple registers), address
// and count (big-endian; a single write's value); a write-multiple takes its values from the
// bytes after it. The harness frames them (MBAP header, byte count) as the driver would: on a
// frame it finds malformed, libmodbus's server sleeps its response timeout (0.5 s) before
// flushing, which would hold raw bytes to a few inputs a second, and that framing is libmodbus's,
// not ours.
#include <unistd.h>

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <vector>

#include "hardware/modbus_emulator.hpp"
#include "tests/fuzz/fuzz_check.hpp"
#include "tests/fuzz/fuzz_socket.hpp"

namespace {

using namespace softarm::hardware;
namespace fuzz = softarm::fuzz;

constexpr int kFirst = 0;
constexpr int kRegisters = 8;

ModbusEmulator& emulator() {
  static const std::unique_ptr<ModbusEmulator> instance = [] {
    ModbusEmulatorConfig config;
    config.first_register = kFirst;
    config.registers = kRegisters;
    config.readback = ReadbackRegisters::kHolding;
    config.readback_base = 0x200;
    config.readback_time_constant_s = 0.05;
    auto e = std::make_unique<ModbusEmulator>(config, [](int first, std::span<const std::uint16_t> values) {
      FUZZ_CHECK(first >= kFirst && first + static_cast<int>(values.size()) <= kFirst + kRegisters);
      FUZZ_CHECK(!values.empty());
    });
    const fuzz::BackgroundThreads quiet;  // the emulator's thread never sees libFuzzer's SIGALRM
    e->start();
    return e;
  }();
  return *instance;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  ModbusEmulator& e = emulator();
  static constexpr std::uint8_t kFunctions[] = {0x03, 0x04, 0x06, 0x10};
  std::vector<std::uint8_t> stream;
  std::uint16_t transaction = 0;
  for (std::size_t at = 0; at + 6 <= size;) {
    const std::uint8_t unit = data[at];
    const std::uint8_t function = kFunctions[data[at + 1] & 0x03];
    const std::uint8_t* fields = data + at + 2;  // address, count (or value)
    at += 6;
    std::vector<std::uint8_t> pdu{function, fields[0], fields[1], fields[2], fields[3]};
    if (function == 0x10) {
      // The byte count is one byte: at most 127 values fit; the count field stays as given.
      const std::size_t values = std::min<std::size_t>(static_cast<std::size_t>(fields[2] << 8 | fields[3]), 127);
      pdu.push_back(static_cast<std::uint8_t>(2 * values));
      for (std::size_t i = 0; i < 2 * values; ++i) pdu.push_back(at < size ? data[at++] : 0);
    }
    ++transaction;
    const std::size_t length = pdu.size() + 1;  // the unit id and the PDU
    stream.insert(stream.end(), {static_cast<std::uint8_t>(transaction >> 8), static_cast<std::uint8_t>(transaction), 0,
                                 0, static_cast<std::uint8_t>(length >> 8), static_cast<std::uint8_t>(length), unit});
    stream.insert(stream.end(), pdu.begin(), pdu.end());
  }

  const int fd = fuzz::connect_loopback(e.port());
  fuzz::send_all(fd, stream.data(), stream.size());  // false: the emulator hung up early
  ::shutdown(fd, SHUT_WR);
  std::uint8_t answer[512];
  while (fuzz::receive(fd, answer, sizeof answer) > 0) {
  }
  ::close(fd);
  return 0;
}
