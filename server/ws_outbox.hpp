// The write side that both WebSocket sessions share (/ws: WsSession, /foxglove: FoxgloveSession):
// the bounded outgoing queue, one write at a time, answers in request order and the stall timer.
// Runs on its session's strand; the session owns it and gives it the hooks it calls back.
//
// Three kinds of message, each bounded:
//   latest  newest-wins slots (the state; Foxglove's state, tip, target, scene and time): at most
//           one unsent message per slot, a newer one replaces it in its place in the queue;
//   event   kept in order; more than ws_queue_limit waiting drops the client;
//   reply   answers, in the order their places were reserved (reserve_reply / fill_reply); the
//           session stops reading while ws_reply_limit of them are outstanding, so replies are
//           bounded by TCP, not by dropping. An urgent reply (the e-stop's ack) jumps the queue.
// A write in flight longer than ws_stall_timeout drops the client: it has stopped reading, and
// nothing it does can make the loop or the other clients wait.
#pragma once

#include <boost/asio/steady_timer.hpp>
#include <boost/beast/core/error.hpp>
#include <boost/beast/core/tcp_stream.hpp>
#include <boost/beast/websocket/stream.hpp>

#include <array>
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <string>
#include <string_view>

namespace softarm::server {

class Hub;

class WsOutbox {
 public:
  using Stream = boost::beast::websocket::stream<boost::beast::tcp_stream>;
  enum class Kind : std::uint8_t { kLatest, kEvent, kReply };

  // The Hub's counters this session's messages count in (/metrics).
  struct Counters {
    std::atomic<std::uint64_t>* latest_sent = nullptr;      // latest messages written
    std::atomic<std::uint64_t>* latest_replaced = nullptr;  // unsent ones a newer one replaced
    std::atomic<std::uint64_t>* dropped_stalled = nullptr;
    std::atomic<std::uint64_t>* dropped_overflow = nullptr;
  };
  struct Hooks {
    // Ends the session: a write failed (ec, what) or the client was dropped ({}, nullptr).
    std::function<void(boost::beast::error_code ec, const char* what)> fail;
    // A reply has left (the session may read again).
    std::function<void()> reply_written;
  };

  struct Message {
    std::shared_ptr<const std::string> payload;
    Kind kind = Kind::kLatest;
    int slot = 0;         // kLatest: which newest-wins slot
    bool urgent = false;  // kReply: ahead of everything queued
    bool binary = false;
    // Written before the payload in the same frame (Foxglove's opcode, subscription id and
    // stamp), so a payload built once is shared by every client.
    std::array<unsigned char, 16> head{};
    std::uint8_t head_bytes = 0;
  };

  WsOutbox(Hub& hub, Stream& ws, const std::string& name, Counters counters, Hooks hooks);

  // Sets a stream up for its accept: the WebSocket timeouts (idle pings) instead of the HTTP
  // ones, the small send buffer, the message limit, the Server header and, when given, the
  // subprotocol the answer names.
  static void prepare(Stream& ws, const Hub& hub, std::string_view subprotocol = {});
  // Whether the session may read its next message: not while ws_reply_limit answers are
  // outstanding (then paused is set, and a new pause counted).
  bool may_read(bool& paused);

  // The session, kept alive by the write and the timer in flight; set before the first push.
  void set_owner(std::weak_ptr<void> owner) { owner_ = std::move(owner); }

  void push(Message message);
  // A place for an answer in request order; fill it now or later. A filled place with an empty
  // text sends nothing (a request that needs no answer still counts while it is outstanding).
  std::uint64_t reserve_reply();
  void fill_reply(std::uint64_t seq, std::shared_ptr<const std::string> text);
  std::size_t outstanding_replies() const;
  bool closed() const { return closed_; }
  // Nothing more is written; what is queued is forgotten.
  void close();

 private:
  void do_write();
  void on_write(boost::beast::error_code ec, std::size_t);
  void on_stall(std::uint64_t generation, boost::beast::error_code ec);
  void drop(const std::string& why, std::atomic<std::uint64_t>* counter);

  Hub& hub_;
  Stream& ws_;
  const std::string& name_;
  const Counters counters_;
  const Hooks hooks_;
  std::weak_ptr<void> owner_;
  std::deque<std::shared_ptr<const std::string>> pending_;  // reserved answers; null: not ready
  std::uint64_t pending_first_ = 0;                         // seq of pending_.front()
  std::deque<Message> queue_;  // one per latest slot, ws_queue_limit events, ws_reply_limit replies
  std::size_t events_queued_ = 0;
  std::size_t replies_queued_ = 0;
  std::size_t urgent_queued_ = 0;
  Message in_flight_;
  bool writing_ = false;
  bool closed_ = false;
  std::uint64_t write_generation_ = 0;
  boost::asio::steady_timer stall_timer_;
};

}  // namespace softarm::server
