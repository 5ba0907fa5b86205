// Tracker over OpenIGTLink (SPEC §8): a client of PLUS Server or 3D Slicer that takes TRANSFORM
// messages whose device names are the configured transform names ("Tip1ToTracker", ...) and
// turns them into tool poses in FMA order (HARDWARE.md "OpenIGTLink").
//
// The I/O thread connects with igtl::ClientSocket, reads 58-byte headers and, for a TRANSFORM
// with a configured name, the 48-byte body, checks its CRC64 (Unpack(1)) and publishes a
// TrackerFrame holding every configured tool's newest pose. Everything else is read past:
// STATUS (PLUS's keep-alive) silently, other types and names counted as skipped. PLUS sends
// nothing for a tool it cannot see, so a tool is kMissing once its newest transform is older
// than `staleness`, both in a published frame and when latest() reads it later (a stalled
// server leaves the last frame in place, with every tool turning kMissing).
//
// Link faults (server closed the connection, socket error, no byte at all for idle_timeout,
// a header that cannot be OpenIGTLink) drop the connection: health kRecovering, reconnect with
// exponential backoff from backoff_min to backoff_max, `reconnects` counted once connected.
#pragma once

#include <array>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "hardware/drivers.hpp"
#include "rt/handoff.hpp"

namespace softarm::hardware {

struct IgtlConfig {
  std::string host = "127.0.0.1";                   // PLUS / Slicer host (name or address)
  int port = 18944;                                 // OpenIGTLink's registered port (PLUS default)
  std::vector<std::string> tools;                   // [1..kMaxTools] transform names, FMA order
  std::chrono::milliseconds staleness{100};         // no fresh transform this long -> kMissing
  std::chrono::milliseconds connect_timeout{1000};  // per connection attempt
  std::chrono::milliseconds idle_timeout{1000};     // no byte at all this long -> reconnect
  std::chrono::milliseconds poll{20};               // receive timeout: how soon stop() is seen
  std::chrono::milliseconds backoff_min{50};        // wait before a reconnect, doubled per failure
  std::chrono::milliseconds backoff_max{2000};
  std::uint64_t max_body_bytes = 64u << 20;  // a larger body means a garbled header
};

class IgtlTracker final : public Tracker {
 public:
  // Not real-time. Throws DeviceError if the configuration is unusable (no tools, more than
  // kMaxTools, a name longer than the header's 20 bytes or repeated, non-positive timeouts).
  explicit IgtlTracker(IgtlConfig config);
  ~IgtlTracker() override;

  // Not real-time: one connection attempt within connect_timeout, then the I/O thread. Throws
  // DeviceError naming host:port if it fails. No-op while running.
  void start() override;
  // Not real-time: returns within about `poll` (the receive timeout) plus the join.
  void stop() noexcept override;

  // Real-time: the newest frame, tools whose transform is older than `staleness` now kMissing.
  // One caller at a time (the control loop): the triple buffer has a single reader.
  bool latest(TrackerFrame& out) noexcept override;
  std::string name() const override { return "igtl"; }

 private:
  class Link;  // one connection (igtl socket, scratch buffer); defined in the .cpp
  enum class Outcome : std::uint8_t { kOk, kStopped, kClosed, kIdle, kGarbage };

  // What the reader gets: the frame and, per tool, when its pose arrived (for staleness).
  struct Slot {
    TrackerFrame frame;
    std::array<SteadyClock::time_point, kMaxTools> seen{};  // [kMaxTools]
  };

  void run(std::unique_ptr<Link> link);
  Outcome read_message(Link& link);
  Outcome read_exact(Link& link, void* data, std::size_t size);
  Outcome skip(Link& link, std::uint64_t size);
  void publish(SteadyClock::time_point now) noexcept;
  std::string endpoint() const;

  IgtlConfig config_;
  int tools_ = 0;
  rt::TripleBuffer<Slot> frames_;

  // I/O thread only.
  std::array<ToolPose, kMaxTools> pose_{};                 // [kMaxTools] newest pose per tool
  std::array<SteadyClock::time_point, kMaxTools> seen_{};  // [kMaxTools] when it arrived
  std::uint64_t sequence_ = 0;

  std::thread thread_;
  StopSignal stop_;
};

}  // namespace softarm::hardware
