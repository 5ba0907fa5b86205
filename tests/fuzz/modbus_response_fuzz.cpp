// Modbus TCP responses, as the pressure-output driver (hardware/modbus_output.cpp) gets them:
// libmodbus parses and checks every response, so the bytes go to libmodbus exactly as the
// driver calls it (a TCP context with the unit id set, function 16 over the write span, then a
// function 3 or 4 read-back), over a socketpair standing in for the module's connection; the
// registers it accepts then go through the driver's own scaling (kpa_from_raw, raw_from_kpa) for
// the channel layouts lab.json can give (12-bit ADAM-6224, 15-bit WAGO 750-559, an inverted
// signal). Beyond memory and UB: a read that succeeds returns exactly the registers asked for,
// their pressures are finite, and a register inside the channel's raw range scales back to
// itself.
//
// Input: byte 0 picks the request (bit 0-1: write, holding read, input read) and whether the
// response carries the request's transaction id (bit 2; without it libmodbus must refuse);
// byte 1 the span (1..123 registers) and channel layout; the rest is the module's answer.
#include <modbus.h>
#include <sys/socket.h>
#include <unistd.h>

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <vector>

#include "hardware/modbus_output.hpp"
#include "tests/fuzz/fuzz_check.hpp"

namespace {

using softarm::hardware::ModbusChannel;

const std::array<ModbusChannel, 3> kLayouts{{
    {0, 0, 0, 0, 4095, 0.0, 100.0},    // ADAM-6224 (HARDWARE.md: GUESS 12-bit)
    {0, 1, 1, 0, 0x7FFF, 0.0, 600.0},  // WAGO 750-559, 0..10 V
    {0, 2, 2, 4095, 0, -20.0, 80.0},   // an inverted signal
}};

// A fresh context over a socketpair: its first request's transaction id, as libmodbus numbers it.
struct Link {
  modbus_t* ctx = nullptr;
  int driver = -1;  // libmodbus's end
  int module = -1;  // ours

  Link() {
    int pair[2];
    FUZZ_CHECK(::socketpair(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0, pair) == 0);
    driver = pair[0];
    module = pair[1];
    ctx = modbus_new_tcp("127.0.0.1", 502);
    FUZZ_CHECK(ctx != nullptr);
    modbus_set_slave(ctx, 1);
    modbus_set_response_timeout(ctx, 0, 200000);
    modbus_set_byte_timeout(ctx, 0, 200000);
    modbus_set_socket(ctx, driver);
  }
  ~Link() {
    modbus_free(ctx);  // does not close the socket
    ::close(driver);
    ::close(module);
  }
  Link(const Link&) = delete;
  Link& operator=(const Link&) = delete;
};

// The transaction id libmodbus gives the first request of a new context (read once from a real
// request rather than assumed).
std::uint16_t first_transaction_id() {
  Link link;
  ::shutdown(link.module, SHUT_WR);
  std::uint16_t dest = 0;
  modbus_read_registers(link.ctx, 0, 1, &dest);  // fails at once: the module end is closed
  std::uint8_t request[12] = {};
  FUZZ_CHECK(::recv(link.module, request, sizeof request, MSG_DONTWAIT) >= 2);
  return static_cast<std::uint16_t>(request[0] << 8 | request[1]);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  static const std::uint16_t transaction_id = first_transaction_id();
  if (size < 2) return 0;
  const int request = data[0] & 0x03;
  const bool same_id = (data[0] & 0x04) != 0;
  const int span = 1 + data[1] % MODBUS_MAX_WRITE_REGISTERS;
  const ModbusChannel& channel =
      kLayouts[static_cast<std::size_t>(data[1] / MODBUS_MAX_WRITE_REGISTERS % kLayouts.size())];
  std::vector<std::uint8_t> answer(data + 2, data + size);
  if (same_id && answer.size() >= 2) {
    answer[0] = static_cast<std::uint8_t>(transaction_id >> 8);
    answer[1] = static_cast<std::uint8_t>(transaction_id & 0xFF);
  }

  Link link;
  if (!answer.empty())
    FUZZ_CHECK(::send(link.module, answer.data(), answer.size(), MSG_NOSIGNAL) == static_cast<ssize_t>(answer.size()));
  ::shutdown(link.module, SHUT_WR);  // after the answer, end of stream: libmodbus never waits

  std::vector<std::uint16_t> registers(static_cast<std::size_t>(span), 0);
  if (request == 0 || request == 3) {
    for (int i = 0; i < span; ++i)
      registers[static_cast<std::size_t>(i)] = softarm::hardware::raw_from_kpa(channel, 10.0 * i);
    const int rc = modbus_write_registers(link.ctx, 0, span, registers.data());
    FUZZ_CHECK(rc == -1 || rc == span);
    return 0;
  }
  std::fill(registers.begin(), registers.end(), 0xA5A5);
  const int rc = request == 1 ? modbus_read_registers(link.ctx, 0x200, span, registers.data())
                              : modbus_read_input_registers(link.ctx, 0x200, span, registers.data());
  FUZZ_CHECK(rc == -1 || rc == span);
  if (rc != span) return 0;
  const int low = std::min(channel.raw_min, channel.raw_max);
  const int high = std::max(channel.raw_min, channel.raw_max);
  for (const std::uint16_t raw : registers) {
    const double kpa = softarm::hardware::kpa_from_raw(channel, raw);
    FUZZ_CHECK(std::isfinite(kpa));
    if (raw >= low && raw <= high) FUZZ_CHECK(softarm::hardware::raw_from_kpa(channel, kpa) == raw);
  }
  return 0;
}
