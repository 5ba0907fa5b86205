// OpenIGTLink headers and bodies into the tracker driver (hardware/igtl_tracker.cpp), exactly as
// it reads a PLUS server: the real IgtlTracker connects to a listener in this process, and each
// input is one connection's whole stream (sent, then closed), so the driver reads it through
// (headers, TRANSFORM bodies with their CRC64, skipped types, garbage) until the end of the
// stream, drops the link and reconnects, which tells that the input is done. Beyond memory and
// UB: every pose the driver publishes as kOk is finite with a unit quaternion, and reconnects
// leave no descriptor behind (counted every 256 inputs).
//
// Byte 0 of an input is not sent: with its bit 0 set, the harness first walks the stream's
// headers and writes each body's true CRC64 into its header, so mutated bodies get past the CRC
// check (libFuzzer cannot solve a CRC computed in an uninstrumented library) and reach the
// driver's handling of the values. Configured tools: "Tip1", "Tip2" (the seeds' device names).
#include <arpa/inet.h>
#include <igtl_util.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <iterator>
#include <memory>
#include <vector>

#include "hardware/igtl_tracker.hpp"
#include "tests/fuzz/fuzz_check.hpp"
#include "tests/fuzz/fuzz_socket.hpp"

namespace {

using namespace softarm::hardware;
namespace fuzz = softarm::fuzz;
using std::chrono::milliseconds;

struct Harness {
  int listener = -1;
  int connection = -1;  // the driver's current connection, accepted
  std::unique_ptr<IgtlTracker> tracker;

  Harness() {
    listener = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    FUZZ_CHECK(listener >= 0);
    sockaddr_in address = fuzz::loopback(0);
    socklen_t length = sizeof address;
    FUZZ_CHECK(::bind(listener, reinterpret_cast<const sockaddr*>(&address), sizeof address) == 0);
    FUZZ_CHECK(::listen(listener, 4) == 0);
    FUZZ_CHECK(::getsockname(listener, reinterpret_cast<sockaddr*>(&address), &length) == 0);
    IgtlConfig config;
    config.host = "127.0.0.1";
    config.port = ntohs(address.sin_port);
    config.tools = {"Tip1", "Tip2"};
    config.poll = milliseconds(5);
    config.idle_timeout = milliseconds(5000);  // an input never waits on it: its stream ends
    config.backoff_min = milliseconds(1);      // reconnect at once: the next input's connection
    config.backoff_max = milliseconds(1);
    config.max_body_bytes = 1u << 20;
    tracker = std::make_unique<IgtlTracker>(config);
    const fuzz::BackgroundThreads quiet;  // the driver's thread never sees libFuzzer's SIGALRM
    tracker->start();                     // connects; the kernel's backlog holds it until accept()
    connection = fuzz::accept_one(listener);
  }
};

long open_descriptors() {
  return std::distance(std::filesystem::directory_iterator("/proc/self/fd"), std::filesystem::directory_iterator{});
}

void check_frame(IgtlTracker& tracker) {
  TrackerFrame frame;
  if (!tracker.latest(frame)) return;
  FUZZ_CHECK(frame.tools == 2);
  for (int i = 0; i < frame.tools; ++i) {
    const ToolPose& pose = frame.tool[static_cast<std::size_t>(i)];
    if (pose.status != ToolStatus::kOk) continue;
    FUZZ_CHECK(pose.position_mm.allFinite());
    FUZZ_CHECK(pose.rotation.coeffs().allFinite());
    FUZZ_CHECK(std::abs(pose.rotation.norm() - 1.0) < 1e-6);
  }
}

// Header (HARDWARE.md): version u16, type[12], name[20], timestamp u64, body size u64, CRC64 u64.
constexpr std::size_t kHeaderBytes = 58;
constexpr std::size_t kBodySizeAt = 42;
constexpr std::size_t kCrcAt = 50;

void fix_crcs(std::vector<std::uint8_t>& stream) {
  for (std::size_t at = 0; at + kHeaderBytes <= stream.size();) {
    std::uint64_t body = 0;
    for (std::size_t i = 0; i < 8; ++i) body = body << 8 | stream[at + kBodySizeAt + i];
    const std::size_t start = at + kHeaderBytes;
    if (body > stream.size() - start) return;
    const std::uint64_t crc = crc64(stream.data() + start, body, 0);
    for (std::size_t i = 0; i < 8; ++i) stream[at + kCrcAt + i] = static_cast<std::uint8_t>(crc >> (56 - 8 * i));
    at = start + static_cast<std::size_t>(body);
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  static Harness harness;
  static const long descriptors = open_descriptors();
  static std::uint64_t inputs = 0;
  if (++inputs % 256 == 0) FUZZ_CHECK(open_descriptors() <= descriptors + 8);
  if (size == 0) return 0;
  std::vector<std::uint8_t> stream(data + 1, data + size);
  if (data[0] & 0x01) fix_crcs(stream);
  fuzz::send_all(harness.connection, stream.data(), stream.size());  // false: the driver dropped the link early
  ::shutdown(harness.connection, SHUT_WR);
  // The driver closes its end once it has read to the end of the stream (or given up on it).
  std::uint8_t sink[256];
  while (fuzz::receive(harness.connection, sink, sizeof sink) > 0) {
  }
  ::close(harness.connection);
  check_frame(*harness.tracker);
  harness.connection = fuzz::accept_one(harness.listener);
  return 0;
}
