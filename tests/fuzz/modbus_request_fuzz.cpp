// Modbus TCP requests into softarm's Modbus emulator (hardware/modbus_emulator.cpp), the one
// place our code reads a Modbus request: libmodbus's modbus_receive frames it, then the
// emulator's own handling (unit id, function, address and count checks against its mapping,
// the write callback) and modbus_reply. Each input is one TCP connection to a real emulator on
// 127.0.0.1: the bytes are sent, the sending side closed, and every answer read until the
// emulator hangs up, so each input is handled whole before the next. Beyond memory and UB:
// every write the emulator reports lies inside its output registers.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>

#include "hardware/modbus_emulator.hpp"
#include "tests/fuzz/fuzz_check.hpp"

namespace {

using namespace softarm::hardware;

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
    e->start();
    return e;
  }();
  return *instance;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  ModbusEmulator& e = emulator();
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  FUZZ_CHECK(fd >= 0);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_port = htons(static_cast<std::uint16_t>(e.port()));
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  FUZZ_CHECK(::connect(fd, reinterpret_cast<const sockaddr*>(&address), sizeof address) == 0);
  std::size_t sent = 0;
  while (sent < size) {
    const ssize_t n = ::send(fd, data + sent, size - sent, MSG_NOSIGNAL);
    if (n <= 0) break;  // the emulator hung up early (it may, on a request it refuses)
    sent += static_cast<std::size_t>(n);
  }
  ::shutdown(fd, SHUT_WR);
  std::uint8_t answer[512];
  while (::recv(fd, answer, sizeof answer, 0) > 0) {
  }
  ::close(fd);
  return 0;
}
